"""Flight planning for vertical aerial photography (seed 146-181, 930-963, 964-1122).

The calculator turns a camera, an area and an image scale (or a ground sample distance) into a
block of parallel strips of vertical photos, and predicts the accuracy the block can reach.

Formulas (seed line numbers in brackets; the full list with the reproduced tables is in
``docs/flight_planning.md``):

=====================================  ==========================================  ===========
quantity                               formula                                     seed
=====================================  ==========================================  ===========
image scale number                     ``m_s = h / f``                             152, 156
flying height above ground / sea       ``h = m_s · f``,  ``Z0 = h + h0``            152, 106
ground sample distance                 ``GSD = m_s · pixel``                       152
photo footprint                        ``m_s · sensor side``                       152
overlaps                               ``p ≈ 60 %``, ``q = 20-40 %``                160
base, strip spacing                    ``b = (1 − p) · L_along``,                  160
                                       ``a = (1 − q) · L_across``
image motion (smear)                   ``Δs = v · t / m_s``                         174-180
maximum exposure time                  ``t_max = m_s · Δs / v``                     172
stereo accuracy                        ``m_XY = m_s · m_x'y'``,                    154
                                       ``m_Z = (h / b) · m_s · m_p``
bundle block (one model, signalised)   ``σ_xy = ±3 µm · m_s``, ``σ_z = ±0.03 ‰ · h``  962
attitude accuracy needed from an INS   ``α = ρ'' · σ_ground / h``                   1093-1102
=====================================  ==========================================  ===========

The seed's line 152 reads ``m_S = 1/f``: the ``h`` of the numerator was extracted onto its own
line (156).  ``h`` is always the flying height **above the terrain**; the seed's refraction table
(106) adds the terrain height ``h0`` to get the height above sea level.

Geometry of the block
---------------------
The flight direction is ``direction_deg`` measured counter-clockwise from the object +X axis
(0° = strips along +X, 90° = strips along +Y).  In the rotated frame ``u`` runs along the strips
and ``v`` across them (``v`` = +90° from ``u``).  Strips are laid out across the bounding box of
the area in that frame:

* **strips**: ``n_s = 1`` if the across-extent ``W`` fits into one footprint, otherwise
  ``n_s = ceil((W − L_across) / a) + 1``; the strips are spaced ``a`` and centred on the box, so
  their footprints together cover ``[v_min, v_max]`` completely.
* **images of a strip**: the strip's swath (the band of one footprint width around its axis) is
  intersected with the area polygon; its along-extent ``L`` (clipped to the polygon, so a
  rotated or irregular area does not get photos far outside) is covered by
  ``n_0 = ceil(L / b) + 1`` photos spaced ``b``, centred on the extent, so the first and the
  last principal points fall on (or just beyond) the area boundary; then ``extra_images``
  (default 1, the usual rule) more photos are added at **each** end.  So
  ``n = ceil(L / b) + 1 + 2 · extra``.  With ``p ≥ 50 %`` every point of the area is then in at
  least two photos of its strip (stereo), the area ends included.
* strips are flown alternately (``serpentine``): odd strips (1, 3, …) in ``direction_deg``,
  even strips back.  Photos are numbered in flight order; image ids are ``S01_001`` …

Attitude: vertical photos, ``ω = φ = 0`` and ``κ`` such that the photo x' axis
(``along_track = "width"``) or y' axis (``"height"``) points along the actual heading, with the
engine's ``R = Rx(ω)·Ry(φ)·Rz(κ)`` (docs/conventions.md): x' maps to object
``(cos κ, sin κ)``, so ``κ = heading`` resp. ``κ = heading − 90°``.

Units: metres and seconds; image quantities in µm where the name says ``_um``; ``f_mm`` and
sensor sizes in mm; angles in degrees in names ending ``_deg``, arc-seconds in ``_arcsec``.
"""
from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field

import numpy as np

from ..errors import DegenerateGeometryError, InputError

__all__ = [
    "RHO_ARCSEC", "INS_ACCURACY_CLASSES", "FlightCamera", "FlightPlan", "plan_flight",
    "write_photo_centres_csv", "MAX_IMAGES", "parse_scale", "flying_height_m", "scale_from_height",
    "gsd_from_scale", "scale_from_gsd", "image_motion_um", "max_exposure_time_s",
    "planimetric_accuracy_m", "height_accuracy_m", "bundle_block_accuracy_m",
    "required_attitude_accuracy_arcsec", "attitude_ground_error_m", "ins_classes_sufficient",
]

#: arc-seconds per radian, ρ'' = 180·3600/π ≈ 206 265
RHO_ARCSEC = 180.0 * 3600.0 / math.pi

#: The seed's classification of INS by the drift of unaided navigation (seed 1040-1059),
#: transcribed as ``{class: {interval: ((pos_lo, pos_hi) [m], (rot_lo, rot_hi) [deg])}}``.
#: "<0.3·10⁻³°" (high class, 1 s) is stored as (0, 0.3e-3).  The rotation cells of the medium
#: (1 h) and low class carry no unit in the seed; they are read as degrees like the others.
INS_ACCURACY_CLASSES = {
    "high": {"1 h": ((300.0, 500.0), (3e-3, 8e-3)),
             "1 min": ((0.3, 0.5), (0.3e-3, 0.5e-3)),
             "1 s": ((0.01, 0.02), (0.0, 0.3e-3))},
    "medium": {"1 h": ((1000.0, 3000.0), (0.01, 0.05)),
               "1 min": ((0.5, 3.0), (4e-3, 5e-3)),
               "1 s": ((0.03, 0.1), (3e-3, 5e-3))},
    "low": {"1 h": ((200e3, 300e3), (1.0, 3.0)),
            "1 min": ((30.0, 50.0), (0.2, 0.3)),
            "1 s": ((0.3, 0.5), (0.01, 0.03))},
}

#: default largest number of photos of :func:`plan_flight` (a block is refused above it)
MAX_IMAGES = 100_000

_EPS = 1e-9   # relative slack of the ceil() rules: 2000 m / 400 m is 5 bases, not 6


# ============================================================================ validation
def _positive(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError("<input>", None, name, f"must be a number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise InputError("<input>", None, name, f"must be finite and > 0, got {value!r}")
    return v


def _finite(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError("<input>", None, name, f"must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise InputError("<input>", None, name, f"must be finite, got {value!r}")
    return v


def _overlap(name: str, value) -> float:
    v = _finite(name, value)
    if not 0.0 <= v < 1.0:
        raise InputError("<input>", None, name,
                         f"must be a fraction in [0, 1) (e.g. 0.6 for 60 %), got {value!r}")
    return v


def _arr_positive(name: str, value) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise InputError("<input>", None, name, f"must be finite and > 0, got {value!r}")
    return a


def _out(a):
    a = np.asarray(a, dtype=float)
    return float(a) if a.ndim == 0 else a


# ============================================================================ scalar rules
def parse_scale(scale) -> float:
    """Image scale number ``m_s`` from ``10000``, ``"10000"``, ``"1:10 000"`` or ``1/10000``.

    Parameters
    ----------
    scale : float or str
        A scale number ``m_s ≥ 1`` (the denominator of 1 : m_s), a ratio ``0 < s < 1``
        (taken as 1 : 1/s), or a text ``"1:m_s"`` (spaces and ``_`` as digit groups allowed).

    Returns
    -------
    float
        ``m_s`` (> 0).
    """
    if isinstance(scale, str):
        text = scale.replace(" ", "").replace("\u00a0", "").replace("_", "")
        if ":" in text:
            num, _, den = text.partition(":")
            m = _positive("scale", den) / _positive("scale", num)
        else:
            m = _positive("scale", text)
    else:
        m = _positive("scale", scale)
    return 1.0 / m if m < 1.0 else m


def flying_height_m(scale_number, f_mm):
    """Flying height above the terrain ``h = m_s · f`` [m] (seed 152/156, table 1083-1091).

    Parameters
    ----------
    scale_number : float or array_like
        Image scale number m_s (1 : m_s).
    f_mm : float or array_like
        Principal distance [mm].

    Returns
    -------
    float or ndarray
        h [m]; e.g. 1 : 10 000 with f = 150 mm gives 1500 m (seed 1087).
    """
    return _out(_arr_positive("scale_number", scale_number) * _arr_positive("f_mm", f_mm) / 1000.0)


def scale_from_height(h_m, f_mm):
    """Image scale number ``m_s = h / f`` (seed 152/156; table 1099-1102: 500 m, 88 mm → 5680).

    Parameters
    ----------
    h_m : float or array_like
        Flying height above the terrain [m].
    f_mm : float or array_like
        Principal distance [mm].

    Returns
    -------
    float or ndarray
        m_s.
    """
    return _out(_arr_positive("h_m", h_m) / (_arr_positive("f_mm", f_mm) / 1000.0))


def gsd_from_scale(scale_number, pixel_size_mm):
    """Ground sample distance ``GSD = m_s · pixel`` [m] (the pixel projected with seed 154's m_s).

    Parameters
    ----------
    scale_number : float or array_like
        m_s.
    pixel_size_mm : float or array_like
        Pixel pitch on the sensor (or scanning pixel of a film photo) [mm].

    Returns
    -------
    float or ndarray
        GSD [m].
    """
    return _out(_arr_positive("scale_number", scale_number)
                * _arr_positive("pixel_size_mm", pixel_size_mm) / 1000.0)


def scale_from_gsd(gsd_m, pixel_size_mm):
    """Scale number ``m_s = GSD / pixel`` for a wanted ground sample distance.

    Parameters
    ----------
    gsd_m : float or array_like
        Ground sample distance [m], > 0.
    pixel_size_mm : float or array_like
        Pixel pitch [mm].

    Returns
    -------
    float or ndarray
        m_s.
    """
    return _out(_arr_positive("gsd_m", gsd_m) / (_arr_positive("pixel_size_mm", pixel_size_mm)
                                                 / 1000.0))


def image_motion_um(speed_m_s, exposure_s, scale_number):
    """Image motion (smear) ``Δs = v · t / m_s`` in the image [µm] (seed 170-180).

    The seed's table (174-180) gives the ground motion ``s = v · t`` for ``t = 0.01 s`` and the
    smear in the photo ``s / m_s``: 150 km/h ≈ 42 m/s → 0.42 m → 84 µm at 1 : 5 000.

    Parameters
    ----------
    speed_m_s : float or array_like
        Ground speed [m/s].
    exposure_s : float or array_like
        Exposure time [s].
    scale_number : float or array_like
        m_s.

    Returns
    -------
    float or ndarray
        Smear in the image [µm].
    """
    v = _arr_positive("speed_m_s", speed_m_s)
    t = _arr_positive("exposure_s", exposure_s)
    return _out(v * t / _arr_positive("scale_number", scale_number) * 1e6)


def max_exposure_time_s(scale_number, image_motion_um, speed_m_s):
    """Longest exposure for an allowed image motion: ``t_max = m_s · Δs / v`` [s] (seed 172).

    Parameters
    ----------
    scale_number : float or array_like
        m_s.
    image_motion_um : float or array_like
        Allowed image motion Δs in the image [µm] (e.g. half a pixel).
    speed_m_s : float or array_like
        Ground speed v [m/s].

    Returns
    -------
    float or ndarray
        t_max [s]; e.g. 1 : 10 000, 42 µm, 42 m/s → 0.01 s (seed 176).
    """
    m = _arr_positive("scale_number", scale_number)
    ds = _arr_positive("image_motion_um", image_motion_um) * 1e-6
    return _out(m * ds / _arr_positive("speed_m_s", speed_m_s))


def planimetric_accuracy_m(scale_number, image_precision_um):
    """Planimetric accuracy of stereo measurement ``m_XY = m_s · m_x'y'`` [m] (seed 154).

    Also the ground size of an image error: "1 µm in the photo corresponds to 2 cm" at
    1 : 20 000 (seed 1093).

    Parameters
    ----------
    scale_number : float or array_like
        m_s.
    image_precision_um : float or array_like
        Precision of the measured image coordinates m_x'y' [µm].

    Returns
    -------
    float or ndarray
        m_XY [m].
    """
    return _out(_arr_positive("scale_number", scale_number)
                * _arr_positive("image_precision_um", image_precision_um) * 1e-6)


def height_accuracy_m(h_m, base_m, scale_number, parallax_precision_um):
    """Height accuracy of stereo measurement ``m_Z = (h / b) · m_s · m_p`` [m] (seed 154).

    Parameters
    ----------
    h_m : float or array_like
        Flying height above the terrain [m].
    base_m : float or array_like
        Photo base b [m].
    scale_number : float or array_like
        m_s.
    parallax_precision_um : float or array_like
        Precision of the measured x-parallax m_p [µm].

    Returns
    -------
    float or ndarray
        m_Z [m].  A small base-to-height ratio b/h makes it large (seed 150).
    """
    h = _arr_positive("h_m", h_m)
    b = _arr_positive("base_m", base_m)
    return _out(h / b * planimetric_accuracy_m(scale_number, parallax_precision_um))


def bundle_block_accuracy_m(scale_number, h_m):
    """Rule-of-thumb accuracy of a bundle block: ``σ_xy = ±3 µm · m_s``, ``σ_z = ±0.03 ‰ · h``.

    Seed 960-962: approximate values "for one model and signalised points with a wide-angle
    camera".

    Parameters
    ----------
    scale_number : float or array_like
        m_s.
    h_m : float or array_like
        Flying height above the terrain [m].

    Returns
    -------
    (sigma_xy, sigma_z) : tuple of float or ndarray
        Planimetric and height standard deviation [m].
    """
    m = _arr_positive("scale_number", scale_number)
    h = _arr_positive("h_m", h_m)
    return _out(3e-6 * m), _out(0.03e-3 * h)


def required_attitude_accuracy_arcsec(ground_accuracy_m, h_m):
    """Attitude accuracy an INS must deliver for a ground accuracy: ``α = ρ'' · σ / h`` ['']

    Seed 1093: "a simple computation (how many arc-seconds is 10 cm from 3 km) shows that the
    rotations must be known to about 7''"; table 1097-1102 for σ = 10 cm.  This is the
    displacement at the nadir (a tilt error dα moves the nadir point by h·dα); a ray at nadir
    angle β is moved by h·dα / cos²β by a tilt about the axis across it, so the rule is the
    minimum requirement at the photo centre.

    Parameters
    ----------
    ground_accuracy_m : float or array_like
        Wanted accuracy on the ground [m] (seed: 0.10 m).
    h_m : float or array_like
        Flying height above the terrain [m].

    Returns
    -------
    float or ndarray
        α [arc-seconds]: 500 m → 41'', 1000 m → 20.6'', 3000 m → 6.9''.
    """
    s = _arr_positive("ground_accuracy_m", ground_accuracy_m)
    return _out(RHO_ARCSEC * s / _arr_positive("h_m", h_m))


def attitude_ground_error_m(attitude_arcsec, h_m):
    """Ground displacement at the nadir caused by an attitude error: ``h · α / ρ''`` [m].

    The inverse of :func:`required_attitude_accuracy_arcsec` (seed 1093-1095: 10-20'' at
    about 1 km give better than 10 cm).

    Parameters
    ----------
    attitude_arcsec : float or array_like
        Attitude (ω, φ) error [arc-seconds], ≥ 0.
    h_m : float or array_like
        Flying height above the terrain [m].

    Returns
    -------
    float or ndarray
        Ground error [m].
    """
    a = np.asarray(attitude_arcsec, dtype=float)
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise InputError("<input>", None, "attitude_arcsec", f"must be finite and ≥ 0, got {attitude_arcsec!r}")
    return _out(a / RHO_ARCSEC * _arr_positive("h_m", h_m))


def ins_classes_sufficient(required_arcsec, interval: str = "1 s") -> list[str]:
    """INS classes of the seed's table (1049-1059) whose rotation drift meets a requirement.

    A class qualifies when the *upper* end of its rotation drift over ``interval`` of unaided
    navigation is at most ``required_arcsec``.

    Parameters
    ----------
    required_arcsec : float
        Required attitude accuracy [''] (e.g. from :func:`required_attitude_accuracy_arcsec`).
    interval : {"1 s", "1 min", "1 h"}
        Time between GNSS updates (unaided navigation).

    Returns
    -------
    list of str
        Qualifying classes, best first (subset of ``["high", "medium", "low"]``).
    """
    req = _positive("required_arcsec", required_arcsec)
    if interval not in INS_ACCURACY_CLASSES["high"]:
        raise InputError("<input>", None, "interval",
                         f"must be one of {sorted(INS_ACCURACY_CLASSES['high'])}, got {interval!r}")
    return [c for c, rows in INS_ACCURACY_CLASSES.items() if rows[interval][1][1] * 3600.0 <= req]


# ============================================================================ camera
@dataclass(frozen=True)
class FlightCamera:
    """A frame camera for flight planning.

    Give the sensor (or film format) size either directly in mm, or as image size in pixels
    times the pixel size; when both are given they must agree within one pixel.

    Parameters
    ----------
    f_mm : float
        Principal distance [mm].
    sensor_width_mm, sensor_height_mm : float, optional
        Format along the photo x' axis (image width) and y' axis (height) [mm]
        (film: 230 × 230).
    width_px, height_px : int, optional
        Image size [px].
    pixel_size_mm : float, optional
        Pixel pitch (digital) or scanning pixel (film) [mm]; needed for a GSD.
    name : str
        Camera id written to ``images.csv`` (default ``"C1"``).
    """

    f_mm: float
    sensor_width_mm: float | None = None
    sensor_height_mm: float | None = None
    width_px: int | None = None
    height_px: int | None = None
    pixel_size_mm: float | None = None
    name: str = "C1"

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "f_mm", _positive("f_mm", self.f_mm))
        if self.pixel_size_mm is not None:
            set_(self, "pixel_size_mm", _positive("pixel_size_mm", self.pixel_size_mm))
        for side, mm_name, px_name in (("width", "sensor_width_mm", "width_px"),
                                       ("height", "sensor_height_mm", "height_px")):
            mm, px = getattr(self, mm_name), getattr(self, px_name)
            if px is not None:
                pxf = _positive(px_name, px)
                if pxf != round(pxf):
                    raise InputError("<input>", None, px_name, f"must be a whole number, got {px!r}")
                px = int(round(pxf))
                set_(self, px_name, px)
            if mm is not None:
                mm = _positive(mm_name, mm)
                set_(self, mm_name, mm)
                if px is not None and self.pixel_size_mm is not None:
                    if abs(px * self.pixel_size_mm - mm) > self.pixel_size_mm:
                        raise InputError(
                            "<input>", None, mm_name,
                            f"{mm} mm disagrees with {px} px × {self.pixel_size_mm} mm "
                            f"= {px * self.pixel_size_mm} mm")
            elif px is not None and self.pixel_size_mm is not None:
                set_(self, mm_name, px * self.pixel_size_mm)
            else:
                raise InputError("<input>", None, mm_name,
                                 f"give the sensor {side} in mm, or {px_name} and pixel_size_mm")
            if px is None and self.pixel_size_mm is not None:
                set_(self, px_name, int(round(getattr(self, mm_name) / self.pixel_size_mm)))

    @classmethod
    def from_pixels(cls, f_mm, width_px, height_px, pixel_size_um, name: str = "C1"):
        """Digital camera from its image size [px] and pixel pitch [µm]."""
        return cls(f_mm=f_mm, width_px=width_px, height_px=height_px,
                   pixel_size_mm=_positive("pixel_size_um", pixel_size_um) / 1000.0, name=name)

    @classmethod
    def film(cls, f_mm, format_mm=230.0, scan_pixel_um=None, name: str = "C1"):
        """Square-format film camera (23 × 23 cm by default), optionally with a scan pixel [µm]."""
        px = None if scan_pixel_um is None else _positive("scan_pixel_um", scan_pixel_um) / 1000.0
        return cls(f_mm=f_mm, sensor_width_mm=format_mm, sensor_height_mm=format_mm,
                   pixel_size_mm=px, name=name)

    def to_camera(self, camera_id: str | None = None):
        """The engine :class:`~engine.geometry.camera.Camera` (pixels, no distortion, PP at the centre).

        Raises
        ------
        InputError
            Without a pixel size (a film camera without a scan pixel).
        """
        if self.pixel_size_mm is None:
            raise InputError("<input>", None, "pixel_size_mm", "needed to express the camera in pixels")
        from ..geometry.camera import Camera
        return Camera(id=self.name if camera_id is None else camera_id, width=self.width_px,
                      height=self.height_px, f=self.f_mm / self.pixel_size_mm,
                      cx=self.width_px / 2.0, cy=self.height_px / 2.0,
                      pixel_size_mm=self.pixel_size_mm)

    def to_dict(self) -> dict:
        return asdict(self)


# ============================================================================ area
def _area_polygon(area) -> np.ndarray:
    """(N, 2) float64 polygon of the area: a vertex list or a box (xmin, ymin, xmax, ymax)."""
    try:
        a = np.asarray(area, dtype=float)
    except (TypeError, ValueError):
        raise InputError("<input>", None, "area", "must be (N, 2) vertices or (xmin, ymin, xmax, ymax)") from None
    if not np.all(np.isfinite(a)):
        raise InputError("<input>", None, "area", "coordinates must be finite")
    if a.shape == (4,):
        x0, y0, x1, y1 = a
        if not (x1 > x0 and y1 > y0):
            raise DegenerateGeometryError(
                f"area: rectangle (xmin, ymin, xmax, ymax) = {tuple(a)} has no extent")
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    if a.ndim != 2 or a.shape[1] != 2:
        raise InputError("<input>", None, "area",
                         f"must be (N, 2) vertices or (xmin, ymin, xmax, ymax), got shape {a.shape}")
    if len(a) >= 2 and np.array_equal(a[0], a[-1]):
        a = a[:-1]                                          # closed ring: drop the repeat
    if len(a) < 3:
        raise DegenerateGeometryError(f"area: a polygon needs at least 3 vertices, got {len(a)}")
    c = a - a.mean(axis=0)
    twice_area = np.sum(c[:, 0] * np.roll(c[:, 1], -1) - np.roll(c[:, 0], -1) * c[:, 1])
    extent = np.ptp(c, axis=0).max()
    if extent == 0 or abs(twice_area) <= 1e-9 * extent ** 2:
        raise DegenerateGeometryError("area: the polygon has (almost) zero area "
                                      "(all vertices coincide or lie on one line)")
    return a.copy()


def _u_extent_in_band(uv: np.ndarray, lo: float, hi: float):
    """(u_min, u_max) of the polygon (ring ``uv``) inside the band ``lo ≤ v ≤ hi``, or None.

    The extremes of u over polygon ∩ band lie on the polygon boundary inside the band, so
    clipping every edge to the band is enough (also for non-convex polygons).
    """
    p, q = uv, np.roll(uv, -1, axis=0)
    us = []
    for (pu, pv), (qu, qv) in zip(p, q):
        dv = qv - pv
        if dv == 0.0:
            if lo <= pv <= hi:
                us += [pu, qu]
            continue
        t0, t1 = sorted(((lo - pv) / dv, (hi - pv) / dv))
        t0, t1 = max(t0, 0.0), min(t1, 1.0)
        if t0 <= t1:
            us += [pu + t0 * (qu - pu), pu + t1 * (qu - pu)]
    return (min(us), max(us)) if us else None


def _count_steps(length: float, step: float) -> int:
    """``ceil(length / step)`` with a relative slack so that exact multiples are not rounded up."""
    return int(math.ceil(length / step - _EPS * max(1.0, length / step)))


def _wrap_deg(a: float) -> float:
    """Angle in degrees to (−180, 180]."""
    w = math.fmod(a, 360.0)
    if w <= -180.0:
        w += 360.0
    elif w > 180.0:
        w -= 360.0
    return w + 0.0


# ============================================================================ the plan
@dataclass(frozen=True, eq=False)
class FlightPlan:
    """Result of :func:`plan_flight` (all lengths in metres).

    Attributes
    ----------
    camera : FlightCamera
    scale_number : float
        m_s (photo scale 1 : m_s).
    gsd_m : float or None
        Ground sample distance (None without a pixel size).
    flying_height_m, flying_height_asl_m, terrain_height_m : float
        h above the terrain, Z0 = h + terrain height, and the reference terrain height.
    footprint_along_m, footprint_across_m : float
        Ground size of one photo along and across the strips.
    base_m, strip_spacing_m : float
        b = (1 − p)·along, a = (1 − q)·across.
    forward_overlap, side_overlap : float
        p and q (fractions).
    direction_deg : float
        Strip direction, counter-clockwise from +X.
    along_track : str
        ``"width"`` (photo x' along the flight) or ``"height"`` (y').
    n_strips : int
    images_per_strip : tuple of int
    base_height_ratio : float
        b / h.
    speed_m_s, exposure_interval_s : float or None
        Ground speed and the time between exposures b / v.
    image_motion_um, max_exposure_time_s : float or None
        Allowed image motion and t_max = m_s·Δs/v (seed 172).
    image_precision_um, parallax_precision_um : float
        m_x'y' and m_p used for the stereo prediction.
    sigma_xy_m, sigma_z_m : float
        Stereo accuracy m_XY, m_Z (seed 154).
    bundle_sigma_xy_m, bundle_sigma_z_m : float
        Bundle-block rule σ_xy = 3 µm·m_s, σ_z = 0.03 ‰·h (seed 962).
    ins_ground_accuracy_m, required_attitude_arcsec : float
        Ground accuracy wanted from direct georeferencing and the INS attitude accuracy it needs
        (seed 1093-1102).
    area : ndarray (M, 2)
        The area polygon.
    image_ids : tuple of str
    strip : ndarray (N,) int
        1-based strip number of every photo.
    photo_centres : ndarray (N, 3)
        X0, Y0, Z0 in flight order.
    kappa_deg : ndarray (N,)
        κ of every photo (ω = φ = 0).
    notes : tuple of str
        Warnings (e.g. a forward overlap below 50 % leaves stereo gaps).
    """

    camera: FlightCamera
    scale_number: float
    gsd_m: float | None
    flying_height_m: float
    flying_height_asl_m: float
    terrain_height_m: float
    footprint_along_m: float
    footprint_across_m: float
    base_m: float
    strip_spacing_m: float
    forward_overlap: float
    side_overlap: float
    direction_deg: float
    along_track: str
    n_strips: int
    images_per_strip: tuple
    base_height_ratio: float
    speed_m_s: float | None
    exposure_interval_s: float | None
    image_motion_um: float | None
    max_exposure_time_s: float | None
    image_precision_um: float
    parallax_precision_um: float
    sigma_xy_m: float
    sigma_z_m: float
    bundle_sigma_xy_m: float
    bundle_sigma_z_m: float
    ins_ground_accuracy_m: float
    required_attitude_arcsec: float
    area: np.ndarray
    image_ids: tuple
    strip: np.ndarray
    photo_centres: np.ndarray
    kappa_deg: np.ndarray
    notes: tuple = field(default=())

    # ------------------------------------------------------------------ derived
    @property
    def n_images(self) -> int:
        return int(len(self.image_ids))

    @property
    def omega_phi_kappa_deg(self) -> np.ndarray:
        """(N, 3) ω, φ, κ in degrees (vertical photos: ω = φ = 0)."""
        z = np.zeros(self.n_images)
        return np.column_stack([z, z, self.kappa_deg])

    def _frame(self):
        t = math.radians(self.direction_deg)
        d = np.array([math.cos(t), math.sin(t)])
        n = np.array([-math.sin(t), math.cos(t)])
        return d, n

    def footprints(self) -> np.ndarray:
        """(N, 4, 2) ground corners of every photo on the reference terrain plane.

        Counter-clockwise, starting at the rear right corner (relative to the strip direction
        ``direction_deg``, not to the heading of a reversed strip).
        """
        d, n = self._frame()
        ha, hc = self.footprint_along_m / 2.0, self.footprint_across_m / 2.0
        offs = np.array([[-ha, -hc], [ha, -hc], [ha, hc], [-ha, hc]])
        corners = offs[:, :1] * d + offs[:, 1:] * n                         # (4, 2)
        return self.photo_centres[:, None, :2] + corners[None]

    def covers(self, xy, tol: float = 1e-6) -> np.ndarray:
        """(M, N) bool: is ground point m inside the footprint of photo n (flat terrain)?

        Parameters
        ----------
        xy : array_like (M, 2)
            Ground points.
        tol : float
            Slack [m] at the footprint edges.
        """
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        d, n = self._frame()
        rel = xy[:, None, :] - self.photo_centres[None, :, :2]
        du, dv = rel @ d, rel @ n
        return ((np.abs(du) <= self.footprint_along_m / 2.0 + tol)
                & (np.abs(dv) <= self.footprint_across_m / 2.0 + tol))

    # ------------------------------------------------------------------ output
    def to_dict(self) -> dict:
        """JSON-ready dictionary (plain floats, ints, lists, strings)."""
        out = {}
        for name in ("scale_number", "gsd_m", "flying_height_m", "flying_height_asl_m",
                     "terrain_height_m", "footprint_along_m", "footprint_across_m", "base_m",
                     "strip_spacing_m", "forward_overlap", "side_overlap", "direction_deg",
                     "along_track", "n_strips", "base_height_ratio", "speed_m_s",
                     "exposure_interval_s", "image_motion_um", "max_exposure_time_s",
                     "image_precision_um", "parallax_precision_um", "sigma_xy_m", "sigma_z_m",
                     "bundle_sigma_xy_m", "bundle_sigma_z_m", "ins_ground_accuracy_m",
                     "required_attitude_arcsec"):
            v = getattr(self, name)
            out[name] = v if v is None or isinstance(v, str) else (
                int(v) if isinstance(v, (int, np.integer)) else float(v))
        out["camera"] = self.camera.to_dict()
        out["n_images"] = self.n_images
        out["images_per_strip"] = [int(k) for k in self.images_per_strip]
        out["area"] = self.area.tolist()
        out["images"] = [
            {"image": i, "strip": int(s), "X0": float(c[0]), "Y0": float(c[1]), "Z0": float(c[2]),
             "omega_deg": 0.0, "phi_deg": 0.0, "kappa_deg": float(k)}
            for i, s, c, k in zip(self.image_ids, self.strip, self.photo_centres, self.kappa_deg)]
        out["notes"] = list(self.notes)
        return out

    def table(self) -> str:
        """Plain-text summary of the plan (one quantity per line, with units and seed lines)."""
        def f(v, fmt, unit=""):
            return "—" if v is None else (format(v, fmt) + (" " + unit if unit else ""))
        rows = [
            ("camera", f"f = {self.camera.f_mm:g} mm, format {self.camera.sensor_width_mm:g} × "
                       f"{self.camera.sensor_height_mm:g} mm", ""),
            ("image scale 1 : m_s", f"1 : {self.scale_number:,.0f}".replace(",", " "), "152"),
            ("ground sample distance", f(None if self.gsd_m is None else self.gsd_m * 100, ".2f", "cm"), ""),
            ("flying height above ground h", f(self.flying_height_m, ".1f", "m"), "152"),
            ("flying height above sea level", f(self.flying_height_asl_m, ".1f", "m"), "106"),
            ("footprint along × across", f"{self.footprint_along_m:.1f} × {self.footprint_across_m:.1f} m", ""),
            ("overlaps p / q", f"{self.forward_overlap * 100:.0f} % / {self.side_overlap * 100:.0f} %", "160"),
            ("base b", f(self.base_m, ".1f", "m"), "160"),
            ("strip spacing a", f(self.strip_spacing_m, ".1f", "m"), "160"),
            ("base-to-height ratio b/h", f(self.base_height_ratio, ".3f"), "150"),
            ("strips", str(self.n_strips), ""),
            ("images per strip", ", ".join(map(str, self.images_per_strip)), ""),
            ("images", str(self.n_images), ""),
            ("speed", f(self.speed_m_s, ".1f", "m/s"), ""),
            ("exposure interval b/v", f(self.exposure_interval_s, ".2f", "s"), ""),
            ("allowed image motion", f(self.image_motion_um, ".1f", "µm"), "170"),
            ("max. exposure time t_max", f(None if self.max_exposure_time_s is None
                                           else self.max_exposure_time_s * 1000, ".2f", "ms"), "172"),
            ("stereo m_XY = m_s·m_x'y'", f(self.sigma_xy_m * 100, ".1f", "cm"), "154"),
            ("stereo m_Z = (h/b)·m_s·m_p", f(self.sigma_z_m * 100, ".1f", "cm"), "154"),
            ("bundle σ_xy = 3 µm·m_s", f(self.bundle_sigma_xy_m * 100, ".1f", "cm"), "962"),
            ("bundle σ_z = 0.03 ‰·h", f(self.bundle_sigma_z_m * 100, ".1f", "cm"), "962"),
            (f"INS attitude for {self.ins_ground_accuracy_m * 100:g} cm",
             f(self.required_attitude_arcsec, ".1f", "''"), "1093-1102"),
        ]
        w = max(len(r[0]) for r in rows)
        wv = max(len(r[1]) for r in rows)
        lines = [f"{name:<{w}}  {val:<{wv}}  {('seed ' + ref) if ref else ''}".rstrip()
                 for name, val, ref in rows]
        lines += [f"note: {n}" for n in self.notes]
        return "\n".join(lines)


def plan_flight(camera: FlightCamera, area, scale=None, gsd_m=None, forward_overlap=0.6,
                side_overlap=0.3, speed_m_s=None, image_motion_px=None, image_motion_um=None,
                terrain_height_m=0.0, direction_deg=0.0, along_track="width", extra_images=1,
                serpentine=True, image_precision_um=3.0, parallax_precision_um=None,
                ins_ground_accuracy_m=0.10, max_images=MAX_IMAGES) -> FlightPlan:
    """Plan a block of parallel strips of vertical photos over an area.

    Parameters
    ----------
    camera : FlightCamera
        The camera.
    area : array_like
        Area polygon ``(M, 2)`` [m] (a closing repeated vertex is allowed), or a rectangle
        ``(xmin, ymin, xmax, ymax)``.
    scale : float or str, optional
        Image scale: ``10000``, ``"1:10000"`` (see :func:`parse_scale`).  Give exactly one of
        ``scale`` and ``gsd_m``.
    gsd_m : float, optional
        Ground sample distance [m] (needs ``camera.pixel_size_mm``).
    forward_overlap, side_overlap : float
        p and q as fractions in [0, 1) (seed 160: p ≈ 0.6, q = 0.2-0.4).
    speed_m_s : float, optional
        Ground speed [m/s]: gives the exposure interval and, with an allowed image motion,
        t_max.
    image_motion_px, image_motion_um : float, optional
        Allowed image motion (at most one of them; pixels need a pixel size).
    terrain_height_m : float
        Reference terrain height above sea level h0 [m]; Z0 = h + h0.
    direction_deg : float
        Strip direction counter-clockwise from +X [deg].
    along_track : {"width", "height"}
        Which photo side lies along the flight: the x' axis (image width, default) or y'.
    extra_images : int
        Photos added at each end of every strip beyond the area (default 1, the usual rule).
    serpentine : bool
        Fly every second strip in the opposite direction (κ + 180°).
    image_precision_um : float
        m_x'y' for m_XY (default 3 µm, the value of the seed's bundle rule, seed 962).
    parallax_precision_um : float, optional
        m_p for m_Z (default: ``image_precision_um``).
    ins_ground_accuracy_m : float
        Ground accuracy for the required INS attitude accuracy (seed: 0.10 m).
    max_images : int
        Largest number of photos planned (default :data:`MAX_IMAGES`): the count is estimated
        from the area, the footprint and the overlaps before anything is allocated, and a
        larger block is refused (``InputError`` naming ``max_images``, with the estimate).

    Returns
    -------
    FlightPlan

    Raises
    ------
    InputError
        (a ``ValueError``) for bad values: overlaps outside [0, 1), non-positive scale, GSD,
        speed or image motion, both or neither of scale / GSD, a GSD or pixel motion without a
        pixel size.
    DegenerateGeometryError
        For an area with fewer than 3 vertices, zero area or a rectangle without extent.
    """
    if not isinstance(camera, FlightCamera):
        raise InputError("<input>", None, "camera", f"must be a FlightCamera, got {type(camera).__name__}")
    p = _overlap("forward_overlap", forward_overlap)
    q = _overlap("side_overlap", side_overlap)
    if (scale is None) == (gsd_m is None):
        raise InputError("<input>", None, "scale", "give exactly one of scale and gsd_m")
    if gsd_m is not None:
        gsd = _positive("gsd_m", gsd_m)
        if camera.pixel_size_mm is None:
            raise InputError("<input>", None, "gsd_m", "a GSD needs the camera's pixel_size_mm")
        m_s = scale_from_gsd(gsd, camera.pixel_size_mm)
    else:
        m_s = parse_scale(scale)
        gsd = None if camera.pixel_size_mm is None else gsd_from_scale(m_s, camera.pixel_size_mm)
    h0 = _finite("terrain_height_m", terrain_height_m)
    theta = _finite("direction_deg", direction_deg)
    if along_track not in ("width", "height"):
        raise InputError("<input>", None, "along_track", f"must be 'width' or 'height', got {along_track!r}")
    if isinstance(extra_images, bool) or not isinstance(extra_images, (int, np.integer)) or extra_images < 0:
        raise InputError("<input>", None, "extra_images", f"must be an integer ≥ 0, got {extra_images!r}")
    m_img = _positive("image_precision_um", image_precision_um)
    m_par = m_img if parallax_precision_um is None else _positive("parallax_precision_um",
                                                                  parallax_precision_um)
    ins_acc = _positive("ins_ground_accuracy_m", ins_ground_accuracy_m)
    v = None if speed_m_s is None else _positive("speed_m_s", speed_m_s)
    if image_motion_px is not None and image_motion_um is not None:
        raise InputError("<input>", None, "image_motion_px", "give image_motion_px or image_motion_um, not both")
    ds_um = None
    if image_motion_um is not None:
        ds_um = _positive("image_motion_um", image_motion_um)
    elif image_motion_px is not None:
        if camera.pixel_size_mm is None:
            raise InputError("<input>", None, "image_motion_px", "pixels need the camera's pixel_size_mm")
        ds_um = _positive("image_motion_px", image_motion_px) * camera.pixel_size_mm * 1000.0
    if isinstance(max_images, bool) or not isinstance(max_images, (int, np.integer)) or max_images < 1:
        raise InputError("<input>", None, "max_images", f"must be an integer ≥ 1, got {max_images!r}")
    poly = _area_polygon(area)

    # ---------------------------------------------------------------- scalar design
    h = flying_height_m(m_s, camera.f_mm)
    side_along, side_across = ((camera.sensor_width_mm, camera.sensor_height_mm)
                               if along_track == "width" else
                               (camera.sensor_height_mm, camera.sensor_width_mm))
    L_along = m_s * side_along / 1000.0
    L_across = m_s * side_across / 1000.0
    b = (1.0 - p) * L_along
    a = (1.0 - q) * L_across

    # ---------------------------------------------------------------- strips in the rotated frame
    t = math.radians(theta)
    d = np.array([math.cos(t), math.sin(t)])
    n = np.array([-math.sin(t), math.cos(t)])
    ref = 0.5 * (poly.min(axis=0) + poly.max(axis=0))       # keeps survey coordinates precise
    rel = poly - ref
    uv = np.column_stack([rel @ d, rel @ n])
    v_min, v_max = uv[:, 1].min(), uv[:, 1].max()
    W = v_max - v_min
    u_len = float(uv[:, 0].max() - uv[:, 0].min())
    with np.errstate(divide="ignore", over="ignore"):
        n_est = (W / a + 1.0 if a > 0 else math.inf) * ((u_len / b if b > 0 else math.inf) + 1.0 + 2.0 * extra_images)
    if not n_est <= max_images:
        raise InputError("<input>", None, "max_images",
                         f"the block would have about {n_est:.3g} photos (base {b:.3g} m, strip spacing {a:.3g} m) "
                         f"> {max_images}: check the scale / GSD or raise max_images")
    n_s = 1 if W <= L_across * (1.0 + _EPS) else _count_steps(W - L_across, a) + 1
    v_c = 0.5 * (v_min + v_max)
    ids, strips, centres, kappas, counts = [], [], [], [], []
    digits_s = max(2, len(str(n_s)))
    for k in range(n_s):
        vk = v_c + (k - (n_s - 1) / 2.0) * a
        ext = _u_extent_in_band(uv, vk - L_across / 2.0, vk + L_across / 2.0)
        if ext is None:    # cannot happen for a connected polygon; never emit an empty strip
            raise DegenerateGeometryError(f"strip {k + 1} does not meet the area")
        u0, u1 = ext
        L = u1 - u0
        n0 = 1 if L <= b * _EPS else _count_steps(L, b) + 1
        j = np.arange(-extra_images, n0 + extra_images, dtype=float)
        us = 0.5 * (u0 + u1) + (j - (n0 - 1) / 2.0) * b
        reverse = serpentine and k % 2 == 1
        heading = theta + (180.0 if reverse else 0.0)
        if reverse:
            us = us[::-1]
        kappa = _wrap_deg(heading if along_track == "width" else heading - 90.0)
        xy = ref + us[:, None] * d + vk * n
        digits_i = max(3, len(str(len(us))))
        for i, (x, y) in enumerate(xy):
            ids.append(f"S{k + 1:0{digits_s}d}_{i + 1:0{digits_i}d}")
            strips.append(k + 1)
            centres.append((x, y, h0 + h))
            kappas.append(kappa)
        counts.append(len(us))

    notes = []
    if p < 0.5:
        notes.append(f"forward overlap {p:.0%} < 50 %: consecutive stereo models leave gaps")
    if not 0.2 <= q <= 0.4:
        notes.append(f"side overlap {q:.0%} outside the usual 20-40 % (seed 160)")
    if p == 0.0:
        notes.append("no forward overlap: no stereo models at all")
    if b / h < 0.45:
        notes.append(f"b/h = {b / h:.2f}: the bundle rule σ_z = 0.03 ‰·h (seed 962) is for "
                     "wide-angle cameras (b/h ≈ 0.6); m_Z = (h/b)·m_s·m_p is the better estimate")

    sxy_b, sz_b = bundle_block_accuracy_m(m_s, h)
    return FlightPlan(
        camera=camera, scale_number=float(m_s), gsd_m=None if gsd is None else float(gsd),
        flying_height_m=float(h), flying_height_asl_m=float(h + h0), terrain_height_m=h0,
        footprint_along_m=float(L_along), footprint_across_m=float(L_across), base_m=float(b),
        strip_spacing_m=float(a), forward_overlap=p, side_overlap=q, direction_deg=theta,
        along_track=along_track, n_strips=int(n_s), images_per_strip=tuple(counts),
        base_height_ratio=float(b / h), speed_m_s=v,
        exposure_interval_s=None if v is None else float(b / v),
        image_motion_um=ds_um,
        max_exposure_time_s=None if (v is None or ds_um is None) else max_exposure_time_s(m_s, ds_um, v),
        image_precision_um=m_img, parallax_precision_um=m_par,
        sigma_xy_m=planimetric_accuracy_m(m_s, m_img),
        sigma_z_m=(math.inf if b == 0 else height_accuracy_m(h, b, m_s, m_par)),
        bundle_sigma_xy_m=sxy_b, bundle_sigma_z_m=sz_b,
        ins_ground_accuracy_m=ins_acc,
        required_attitude_arcsec=required_attitude_accuracy_arcsec(ins_acc, h),
        area=poly, image_ids=tuple(ids), strip=np.asarray(strips, dtype=int),
        photo_centres=np.asarray(centres, dtype=float).reshape(-1, 3),
        kappa_deg=np.asarray(kappas, dtype=float), notes=tuple(notes))


# ============================================================================ CSV
_PROJECT_COLUMNS = ("image", "camera", "file", "X0", "Y0", "Z0", "omega", "phi", "kappa",
                    "sX0", "sY0", "sZ0", "somega", "sphi", "skappa")
_STRIP_COLUMNS = ("image", "strip", "X0", "Y0", "Z0", "omega", "phi", "kappa")


def _num(v: float, decimals: int) -> str:
    return repr(round(float(v), decimals) + 0.0)


def write_photo_centres_csv(plan: FlightPlan, path, camera_id: str | None = None,
                            strip_column: bool = False, decimals: int = 4) -> str:
    """Write the planned photo centres, atomically (temporary file + ``os.replace``).

    By default the file is a valid project ``images.csv`` (docs/project_format.md): columns
    ``image,camera,file,X0,Y0,Z0,omega,phi,kappa,sX0,sY0,sZ0,somega,sphi,skappa`` with a blank
    ``file`` and blank σ, angles in degrees (ω = φ = 0, κ along the flight, see the module
    docstring).  The strip is carried by the image id (``S02_005``) and by a ``# strip …``
    comment line before each strip, because ``images.csv`` has no strip column (an unknown
    column is an error there).  With ``strip_column=True`` the mission list
    ``image,strip,X0,Y0,Z0,omega,phi,kappa`` is written instead (not a project file).

    Parameters
    ----------
    plan : FlightPlan
    path : str or os.PathLike
        Target file (typically ``<project>/images.csv``).
    camera_id : str, optional
        Camera id for the ``camera`` column (default ``plan.camera.name``).
    strip_column : bool
        Write the mission list with a ``strip`` column instead of ``images.csv``.
    decimals : int
        Decimals of the coordinates (default 4: 0.1 mm) and of the angles (+6).

    Returns
    -------
    str
        The path written.
    """
    from ..io.atomic import write_files_atomically

    if not isinstance(plan, FlightPlan):
        raise InputError("<input>", None, "plan", f"must be a FlightPlan, got {type(plan).__name__}")
    cam = plan.camera.name if camera_id is None else str(camera_id)
    if not strip_column and (not cam.strip() or cam.strip().startswith("#") or
                             any(c in cam for c in ',"\r\n')):
        raise InputError("<input>", None, "camera_id", f"unusable camera id {cam!r}")
    cols = _STRIP_COLUMNS if strip_column else _PROJECT_COLUMNS
    lines = [
        f"# flight plan: 1:{plan.scale_number:.0f}, f = {plan.camera.f_mm:g} mm, "
        f"h = {plan.flying_height_m:.2f} m above ground, terrain {plan.terrain_height_m:g} m, "
        f"p = {plan.forward_overlap:g}, q = {plan.side_overlap:g}, direction {plan.direction_deg:g} deg",
        ",".join(cols)]
    last = None
    for img, s, c, k in zip(plan.image_ids, plan.strip, plan.photo_centres, plan.kappa_deg):
        if s != last and not strip_column:
            lines.append(f"# strip {s}: kappa {k:g} deg")
            last = s
        X, Y, Z = (_num(x, decimals) for x in c)
        kap = _num(k, decimals + 6)
        if strip_column:
            lines.append(",".join([img, str(int(s)), X, Y, Z, "0.0", "0.0", kap]))
        else:
            lines.append(",".join([img, cam, "", X, Y, Z, "0.0", "0.0", kap, "", "", "", "", "", ""]))
    target = os.fspath(path)
    write_files_atomically({target: "\n".join(lines) + "\n"})
    return target
