"""Systematic corrections of photo coordinates (seed 62-145).

* balanced radial lens distortion and its relation to the Brown model of :mod:`engine.geometry.camera`
  (seed 62-73);
* what an image error means on the ground (seed 74);
* atmospheric refraction (seed 94-117);
* earth curvature (seed 119-144).

All photo coordinates are ``(x', y')`` in **millimetres** relative to the principal point
(``(N, 2)`` arrays, or ``(2,)`` for a single point); radial distances ``r_mm`` likewise.
Heights are in kilometres (``h_km``) where the seed's formulas use km, metres (``h_m``) otherwise.

Sign conventions
----------------
Displacement functions (``*_dr``) return the *magnitude* of the radial image displacement
caused by the effect, in mm.  The ``correct_*`` functions return corrected coordinates:

========================  ============================  ==================================
effect                    displaces the image point     the correction moves it
========================  ============================  ==================================
atmospheric refraction    outwards (away from the PP)   inwards:  r_corr = r − Δr'
earth curvature           inwards (towards the PP)      outwards: r_corr = r + Δr'_Z
========================  ============================  ==================================

Refraction bends the rays so that they arrive at the camera more steeply inclined than the
straight line to the object point (Δα = k·tan α > 0), hence outwards.  Earth curvature: an
object point at horizontal distance D from the nadir lies D²/(2R) below the tangent plane of the
nadir, so (like relief displacement of a point below the datum) it is imaged closer to the
principal point; extending the radius by Δr'_Z makes the photo correspond to a projection of
the terrain onto the tangent plane, which is what a computation in map-projection coordinates
(e.g. S-JTSK eastings/northings with heights) treated as Cartesian assumes.  In a true
Cartesian (geocentric or local topocentric) object system no curvature correction is applied.
Both are the usual conventions of the photogrammetric literature (e.g. Kraus, Photogrammetry;
Wolf & Dewitt, Elements of Photogrammetry): the two effects act in opposite directions.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..errors import InputError
from .guards import check_result

__all__ = [
    "EARTH_RADIUS_KM", "refraction_k", "refraction_dr", "correct_refraction", "displace_refraction",
    "earth_curvature_dr", "correct_earth_curvature", "displace_earth_curvature",
    "balanced_radial_dr", "balanced_to_brown", "brown_to_balanced", "BrownRadial", "BalancedRadial",
    "ground_error_from_image_error",
]

#: mean earth radius [km] used by default for the curvature correction
EARTH_RADIUS_KM = 6371.0


def _positive(name: str, value) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise InputError("<input>", None, name, f"must be finite and > 0, got {value!r}")
    return a


def _xy(xy_mm) -> np.ndarray:
    xy = np.asarray(xy_mm, dtype=float)
    if xy.shape[-1] != 2:
        raise InputError("<input>", None, "xy_mm", f"expected shape (N, 2) or (2,), got {xy.shape}")
    if not np.all(np.isfinite(xy)):
        raise InputError("<input>", None, "xy_mm", "non-finite photo coordinate")
    return xy


def _radial_model(xy_mm, scale, steps: int, what: str) -> np.ndarray:
    """A radial displacement ``xy_obs = xy · scale(r²)`` (``steps`` = 0, r the ideal radius) or
    its inverse by ``steps`` fixed-point steps ``xy = xy_obs / scale(r²)``; the result checked
    finite (:class:`IllConditionedError`: f far too small for the coordinates, or a correction
    that reaches the principal distance)."""
    xy = _xy(xy_mm)
    if steps == 0:
        out = xy * scale(np.sum(xy * xy, axis=-1, keepdims=True))
    else:
        out = xy.copy()
        for _ in range(steps):
            out = xy / scale(np.sum(out * out, axis=-1, keepdims=True))
    check_result(what, xy=out)
    return out


def _refraction_scale(f_mm, h_km, h0_km):
    """``r² ↦ 1 + k (1 + r²/f²)`` of the refraction displacement (seed 96)."""
    f = float(_positive("f_mm", f_mm))
    k = refraction_k(h_km, h0_km)
    return lambda r2: 1.0 + k * (1.0 + r2 / f ** 2)


def _curvature_scale(f_mm, h_km, R_km):
    """``r² ↦ 1 − h/(2R) · r²/f²`` of the earth-curvature displacement (seed 121)."""
    c = float(_positive("h_km", h_km)) / (2.0 * float(_positive("R_km", R_km)))
    f = float(_positive("f_mm", f_mm))
    return lambda r2: 1.0 - c * r2 / f ** 2


# ============================================================================ refraction
def refraction_k(h_km, h0_km):
    """Refraction constant ``k`` [rad] of the seed's standard-atmosphere model (seed 96-98).

    ``k = 0.00241 · ( h / (h² − 6h + 250) − h0² / (h · (h0² − 6h0 + 250)) )``

    with the refraction angle ``Δα = k · tan α`` for a ray at nadir angle α.

    Parameters
    ----------
    h_km : float or array_like
        Flying height **above sea level** [km] (in the seed's table h = m_s·f + h0).
    h0_km : float or array_like
        Terrain height above sea level [km].

    Returns
    -------
    float or ndarray
        ``k`` in radians (≈ 1e-5 for h = 1.3 km, h0 = 0.5 km).

    Notes
    -----
    The model describes the troposphere / lower stratosphere (aerial photography up to
    ≈ 10-15 km); it is not meant for satellite heights (see the 1:800 000 row of seed 117).
    """
    h = _positive("h_km", h_km)
    h0 = np.asarray(h0_km, dtype=float)
    k = 0.00241 * (h / (h * h - 6.0 * h + 250.0) - h0 * h0 / (h * (h0 * h0 - 6.0 * h0 + 250.0)))
    return float(k) if k.ndim == 0 else k


def refraction_dr(r_mm, f_mm, h_km, h0_km):
    """Radial image displacement by atmospheric refraction, ``Δr' = k (r' + r'³/f²)`` [mm].

    Derivation: ``r' = f tan α`` ⇒ ``dr'/dα = f / cos²α = f (1 + tan²α)``, so
    ``Δr' = f (1 + tan²α) · k tan α = k (r' + r'³ / f²)`` (seed 96).

    Parameters
    ----------
    r_mm : float or array_like
        Radial distance from the principal point [mm].
    f_mm : float
        Principal distance [mm].
    h_km, h0_km : float
        Flying height and terrain height above sea level [km].

    Returns
    -------
    float or ndarray
        Outward displacement [mm] (positive).  The seed's table (seed 106-116) is
        reproduced with r' = 130 mm, see tests/test_corrections.py.
    """
    f = _positive("f_mm", f_mm)
    r = np.asarray(r_mm, dtype=float)
    dr = refraction_k(h_km, h0_km) * (r + r ** 3 / f ** 2)
    return float(dr) if np.ndim(dr) == 0 else dr


def displace_refraction(xy_mm, f_mm, h_km, h0_km) -> np.ndarray:
    """Forward model: ideal photo coordinates → coordinates displaced by refraction (outwards).

    ``xy_obs = xy · (1 + k (1 + r²/f²))`` with r the ideal radius.

    Parameters
    ----------
    xy_mm : array_like, shape (N, 2) or (2,)
    f_mm : float
    h_km, h0_km : float

    Returns
    -------
    ndarray, same shape as ``xy_mm``
    """
    return _radial_model(xy_mm, _refraction_scale(f_mm, h_km, h0_km), 0, "refraction")


def correct_refraction(xy_mm, f_mm, h_km, h0_km) -> np.ndarray:
    """Remove the refraction displacement from measured photo coordinates (moves them inwards).

    Exact inverse of :func:`displace_refraction` (a few fixed-point steps; to first order
    ``xy_corr = xy · (1 − k (1 + r²/f²))``, the difference is O(k²) ≈ 1e-10 relative).

    Parameters
    ----------
    xy_mm : array_like, shape (N, 2) or (2,)
        Measured photo coordinates relative to the principal point [mm].
    f_mm, h_km, h0_km : float
        As in :func:`refraction_dr`.

    Returns
    -------
    ndarray, same shape as ``xy_mm``
        Corrected coordinates, radius reduced by Δr'.
    """
    return _radial_model(xy_mm, _refraction_scale(f_mm, h_km, h0_km), 4, "refraction correction")


# ============================================================================ earth curvature
def earth_curvature_dr(r_mm, f_mm, h_km, R_km: float = EARTH_RADIUS_KM):
    """Radial image displacement by earth curvature, ``Δr'_Z = h/(2R) · r'³/f²`` [mm] (seed 121).

    Parameters
    ----------
    r_mm, f_mm : float or array_like, float
        Radial distance from the principal point and the principal distance [mm].
    h_km : float
        Flying height **above the terrain** [km] (the seed's table uses h = m_s·f).
    R_km : float
        Earth radius [km] (mean radius by default).  With 6370-6378 km, 10 of the 12 rows
        of the seed's table (seed 130-144) round to the printed values; 1:20 000 / 85 mm gives
        40.6 µm for a printed 40 and 1:10 000 / 85 mm gives 19.1 µm for a printed 17 (a typo,
        see tests/test_corrections.py).

    Returns
    -------
    float or ndarray
        Inward displacement magnitude [mm] (positive).
    """
    f = _positive("f_mm", f_mm)
    h = _positive("h_km", h_km)
    R = _positive("R_km", R_km)
    r = np.asarray(r_mm, dtype=float)
    dr = h / (2.0 * R) * r ** 3 / f ** 2
    return float(dr) if np.ndim(dr) == 0 else dr


def displace_earth_curvature(xy_mm, f_mm, h_km, R_km: float = EARTH_RADIUS_KM) -> np.ndarray:
    """Forward model: tangent-plane photo coordinates → coordinates displaced by curvature (inwards).

    ``xy_obs = xy · (1 − h/(2R) · r²/f²)``, r the undisplaced radius.

    Parameters
    ----------
    xy_mm : array_like, shape (N, 2) or (2,)
    f_mm, h_km, R_km : float
        As in :func:`earth_curvature_dr`.

    Returns
    -------
    ndarray, same shape as ``xy_mm``
    """
    return _radial_model(xy_mm, _curvature_scale(f_mm, h_km, R_km), 0, "earth curvature")


def correct_earth_curvature(xy_mm, f_mm, h_km, R_km: float = EARTH_RADIUS_KM) -> np.ndarray:
    """Apply the earth-curvature correction (moves points outwards by Δr'_Z, seed 119-124).

    The corrected photo corresponds to a projection of the terrain onto the tangent plane at
    the nadir, as needed when object coordinates are map-projection coordinates treated as
    Cartesian.  Exact inverse of :func:`displace_earth_curvature` (fixed point; to first order
    ``xy_corr = xy · (1 + h/(2R) · r²/f²)``).

    Parameters
    ----------
    xy_mm : array_like, shape (N, 2) or (2,)
        Measured photo coordinates [mm] about the principal point.
    f_mm, h_km, R_km : float
        Principal distance [mm], flying height above the terrain [km] and earth radius [km]
        (as in :func:`earth_curvature_dr`).

    Returns
    -------
    ndarray, same shape as ``xy_mm``
        Corrected coordinates, radius increased by Δr'_Z.

    Notes
    -----
    The seed (seed 122-124) adds that in non-flat terrain a further correction Δr'_H acting
    against Δr'_Z applies; it is not modelled here.
    """
    return _radial_model(xy_mm, _curvature_scale(f_mm, h_km, R_km), 6, "earth-curvature correction")


# ============================================================================ balanced distortion
class BrownRadial(NamedTuple):
    """Brown radial terms on normalised coordinates with the principal distance ``f_mm``."""

    k1: float
    k2: float
    f_mm: float


class BalancedRadial(NamedTuple):
    """Balanced radial distortion ``a1 [mm⁻²], a2 [mm⁻⁴]`` about ``r0_mm`` with nominal ``f_mm``."""

    a1: float
    a2: float
    r0_mm: float
    f_mm: float


def balanced_radial_dr(r_mm, a1, a2, r0_mm):
    """Balanced radial distortion ``Δr = a1 r (r² − r0²) + a2 r (r⁴ − r0⁴)`` (seed 70).

    The polynomial vanishes at ``r = 0`` and ``r = r0``: the linear part of the radial
    distortion has been moved into the principal distance ("balanced" / calibrated focal length)
    so that the distortion is zero on the circle r0 and small over the format.

    Parameters
    ----------
    r_mm : float or array_like
        Radial distance [mm].
    a1 : float
        [mm⁻²]
    a2 : float
        [mm⁻⁴]
    r0_mm : float
        Radius of zero distortion [mm].

    Returns
    -------
    float or ndarray
        Δr [mm].  In the seed's notation it is applied as ``r' = r'_measured + Δr'`` (seed 62);
        :func:`balanced_to_brown` reads it as the displacement of the image point from its
        ideal position, ``r_d = r + Δr(r)`` (see there).
    """
    r = np.asarray(r_mm, dtype=float)
    r02 = float(r0_mm) ** 2
    dr = a1 * r * (r * r - r02) + a2 * r * (r ** 4 - r02 * r02)
    return float(dr) if np.ndim(dr) == 0 else dr


def balanced_to_brown(a1, a2, r0_mm, f_mm) -> BrownRadial:
    """Express a balanced radial distortion as Brown ``k1, k2`` plus a changed principal distance.

    With the ideal image radius ``r = f ρ`` (``ρ = tan α``, the normalised radius of the ray)
    and the distorted radius ``r_d = r + Δr(r)``::

        r_d = r (1 − a1 r0² − a2 r0⁴) + a1 r³ + a2 r⁵
            = f' ρ (1 + k1 ρ² + k2 ρ⁴)

    so the linear term is absorbed into ``f' = f (1 − a1 r0² − a2 r0⁴)`` and
    ``k1 = a1 f³ / f' = a1 f² / c``, ``k2 = a2 f⁵ / f' = a2 f⁴ / c`` with
    ``c = 1 − a1 r0² − a2 r0⁴``.  ``k1, k2`` act on normalised coordinates ρ exactly as in
    :meth:`engine.geometry.camera.Camera.distort_normalized`, and ``f'`` is the principal distance that
    camera must use.  If the balanced coefficients are a *correction* in the seed's sense
    (``r = r_measured + Δr``), negate ``a1, a2`` first (exact to first order in the distortion).

    Parameters
    ----------
    a1 : float
        [mm⁻²]
    a2 : float
        [mm⁻⁴]
    r0_mm : float
        Radius of zero balanced distortion [mm].
    f_mm : float
        Principal distance the balanced polynomial refers to [mm].

    Returns
    -------
    BrownRadial
        ``(k1, k2, f_mm=f')`` (k1, k2 dimensionless).
    """
    f = float(_positive("f_mm", f_mm))
    r02 = float(r0_mm) ** 2
    c = 1.0 - a1 * r02 - a2 * r02 * r02
    if not c > 0:
        raise InputError("<input>", None, "a1/a2", "1 − a1 r0² − a2 r0⁴ must be > 0")
    return BrownRadial(float(a1 * f ** 2 / c), float(a2 * f ** 4 / c), float(c * f))


def brown_to_balanced(k1, k2, f_mm, r0_mm) -> BalancedRadial:
    """Inverse of :func:`balanced_to_brown`: balanced ``a1, a2`` about ``r0`` and the nominal f.

    Given ``r_d = f ρ (1 + k1 ρ² + k2 ρ⁴)`` find ``(a1, a2, F)`` with
    ``r_d = F ρ + Δr(F ρ)``: matching powers of ρ gives ``a1 F³ = f k1``, ``a2 F⁵ = f k2`` and
    ``F (1 − a1 r0² − a2 r0⁴) = f``, i.e. ``F⁵ − f F⁴ − f k1 r0² F² − f k2 r0⁴ = 0``, solved by
    Newton's method from ``F = f``.

    Parameters
    ----------
    k1, k2 : float
        Brown radial coefficients on normalised coordinates.
    f_mm : float
        Principal distance of the Brown model [mm].
    r0_mm : float
        Wanted radius of zero balanced distortion [mm].

    Returns
    -------
    BalancedRadial
        ``(a1 [mm⁻²], a2 [mm⁻⁴], r0_mm, f_mm=F)``.
    """
    f = float(_positive("f_mm", f_mm))
    r02 = float(r0_mm) ** 2
    F = f
    for _ in range(50):
        g = F ** 5 - f * F ** 4 - f * k1 * r02 * F ** 2 - f * k2 * r02 * r02
        dg = 5 * F ** 4 - 4 * f * F ** 3 - 2 * f * k1 * r02 * F
        step = g / dg
        F -= step
        if abs(step) <= 1e-15 * f:
            break
    if not (np.isfinite(F) and F > 0):
        raise InputError("<input>", None, "k1/k2", "no positive nominal principal distance exists")
    return BalancedRadial(float(f * k1 / F ** 3), float(f * k2 / F ** 5), float(r0_mm), float(F))


# ============================================================================ error propagation
def ground_error_from_image_error(d_image_mm, f_mm, h_m):
    """Ground (planimetric) error of an image error for a vertical photo: ``d · h / f`` [m].

    Seed 74: 200 µm of radial distortion at the edge of a 6×6 cm photo taken from 1 km with
    f = 80 mm corresponds to 0.2 mm · 1000 m / 80 mm = 2.5 m in position.

    Parameters
    ----------
    d_image_mm : float or array_like
        Image error [mm].
    f_mm : float
        Principal distance [mm].
    h_m : float
        Flying height above the terrain [m].

    Returns
    -------
    float or ndarray
        Error on the ground [m] (image scale number m_s = h/f times the image error).
    """
    f = _positive("f_mm", f_mm)
    d = np.asarray(d_image_mm, dtype=float) * np.asarray(h_m, dtype=float) / f
    return float(d) if np.ndim(d) == 0 else d
