"""Background masks of photos: automatic masks for uniform or dark backgrounds, and the options.

A mask is a numpy bool array ``(H, W)`` at the photo's full resolution, True = object pixel,
False = background (:mod:`engine.io.masks`: the user's mask files, their naming and reader).
:class:`MaskMode` says which masks a stage uses (``none``, ``files`` — the default —, ``auto``);
:class:`MaskOptions` holds the mode and the parameters of :func:`auto_mask`.

The automatic mask (:func:`auto_mask`)
--------------------------------------
For an object photographed in front of a uniform (turntable, studio sweep) or dark background:

1. the image is smoothed (Gaussian, σ = ``smooth_px``) against sensor noise;
2. the **background colour** is the per-channel median of a band along the image border
   (``border_fraction`` of the smaller side, at least 1 px): the border shows background;
3. every pixel's Euclidean RGB **distance** to that colour is thresholded: at ``threshold``
   when given, else at the Otsu threshold of the distances, but never below the border's noise
   level ``median + noise_factor · 1.4826 · MAD`` of the border's own distances (so that a
   photo with no object does not split its noise in two);
4. a morphological **opening** (radius ``open_px``) removes specks, a **closing** (``close_px``)
   bridges narrow gaps;
5. the **object** is every 8-connected component of at least ``min_object_fraction`` of the
   image (a component touching the border is kept too when it is that large: an object cut by
   the frame); smaller ones are background;
6. **holes** (background regions enclosed by the object, e.g. its dark or background-coloured
   parts that pure thresholding punches out) are filled (``fill_holes``) up to
   ``max_hole_fraction`` of the image: a larger enclosed region is what one sees *through*
   the object (between columns, between an arm and the body) and stays background;
7. a safety **margin** of ``margin_px`` grows the mask outwards.

Rule for a photo without an object: when no component reaches ``min_object_fraction``, the
mask is all False (nothing of the photo is used) — not an error, so that one empty frame of a
turntable series does not stop the others; the stages then treat that photo as fully masked.

Not for cluttered backgrounds: the border must show the background only.  The morphology works
on Euclidean distance transforms (cost independent of the radii), at full resolution.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..io.masks import MaskMode
from ..options import check, check_real, enum_option

__all__ = ["MaskMode", "MaskOptions", "auto_mask"]

_OWNER = "mask options"


@dataclass
class MaskOptions:
    """Which masks are used, and the parameters of :func:`auto_mask` (:meth:`validate` checks them).

    Attributes
    ----------
    mode : MaskMode
        ``none``: no masks; ``files``: the user's ``<photo>.mask.png`` where one exists;
        ``auto``: the user's file where one exists, :func:`auto_mask` elsewhere.
    border_fraction : float
        Width of the border band that gives the background colour, as a fraction of the smaller
        image side (at least 1 px), in (0, 0.25].
    smooth_px : float
        σ of the Gaussian smoothing before thresholding [px], ≥ 0 (0 = none).
    threshold : float or None
        Fixed RGB distance to the background colour (0–255 scale, > 0) above which a pixel is
        object; None = automatic (Otsu, at least the border's noise level).
    noise_factor : float
        The automatic threshold is at least ``median + noise_factor · σ`` of the border's
        distances (σ = 1.4826 · MAD), ≥ 0.
    min_object_fraction : float
        Smallest kept component, as a fraction of the image's pixels, in (0, 1].
    open_px, close_px : float
        Radii of the morphological opening and closing [px], ≥ 0 (0 = none).
    fill_holes : bool
        Fill the background regions enclosed by the object.
    max_hole_fraction : float or None
        Largest filled hole, as a fraction of the image's pixels, in (0, 1]; larger enclosed
        regions are see-through gaps and stay background (None = fill every hole).
    margin_px : float
        Outward safety margin added to the mask [px], ≥ 0.
    """

    mode: MaskMode = MaskMode.FILES     # none | files (user <photo>.mask.png) | auto (files, else automatic)
    border_fraction: float = 0.02       # border band giving the background colour (of the smaller side)
    smooth_px: float = 1.0              # px, σ of the Gaussian smoothing before thresholding (0 = none)
    threshold: float | None = None      # RGB distance (0–255) to the background; None = Otsu ≥ noise level
    noise_factor: float = 6.0           # automatic threshold ≥ median + noise_factor·σ of the border
    min_object_fraction: float = 0.005  # smallest kept component (fraction of the image's pixels)
    open_px: float = 2.0                # px, radius of the opening (removes specks; 0 = none)
    close_px: float = 2.0               # px, radius of the closing (bridges gaps; 0 = none)
    fill_holes: bool = True             # fill background regions enclosed by the object ...
    max_hole_fraction: float | None = 0.001  # ... up to this fraction of the image (larger: see-through gaps)
    margin_px: float = 0.0              # px, outward safety margin

    def validate(self) -> "MaskOptions":
        """Check every field (``mode`` becomes a :class:`MaskMode`); returns ``self``.

        Raises
        ------
        InputError
            ``<mask options>: <field>: <problem>`` for the first bad field.
        """
        o = _OWNER
        self.mode = enum_option(MaskMode, self.mode, o, "mode")
        check_real(self, o, "border_fraction", 0.0, 0.25, lo_open=True)
        check_real(self, o, "smooth_px", 0.0, 100.0)
        check_real(self, o, "threshold", 0.0, 442.0, lo_open=True, none=True)  # 442 > √3·255
        check_real(self, o, "noise_factor", 0.0, 1e3)
        check_real(self, o, "min_object_fraction", 0.0, 1.0, lo_open=True)
        for name in ("open_px", "close_px", "margin_px"):
            check_real(self, o, name, 0.0, 1e4)
        check(isinstance(self.fill_holes, (bool, np.bool_)), o, "fill_holes",
              f"must be True or False, got {self.fill_holes!r}")
        check_real(self, o, "max_hole_fraction", 0.0, 1.0, lo_open=True, none=True)
        return self

    def to_dict(self) -> dict:
        """The fields for JSON (``mode`` as its string)."""
        return {k: (str(v) if k == "mode" else v) for k, v in self.__dict__.items()}

    def key(self) -> tuple:
        """The validated values as a hashable tuple (a cache key)."""
        v = self.validate()
        return (str(v.mode), float(v.border_fraction), float(v.smooth_px),
                None if v.threshold is None else float(v.threshold), float(v.noise_factor),
                float(v.min_object_fraction), float(v.open_px), float(v.close_px), bool(v.fill_holes),
                None if v.max_hole_fraction is None else float(v.max_hole_fraction),
                float(v.margin_px))


# ------------------------------------------------------------------------------ morphology
def _dilate(m: np.ndarray, r: float) -> np.ndarray:
    """Pixels within Euclidean distance ``r`` of ``m`` (outside the image: not in ``m``)."""
    from scipy import ndimage
    if r <= 0 or not m.any() or m.all():
        return m.copy()
    return ndimage.distance_transform_edt(~m) <= r


def _erode(m: np.ndarray, r: float) -> np.ndarray:
    """Pixels farther than ``r`` from the complement of ``m`` (outside the image counts as
    ``m``: an object cut by the frame is not eroded there)."""
    from scipy import ndimage
    if r <= 0 or not m.any() or m.all():
        return m.copy()
    return ndimage.distance_transform_edt(m) > r


def _otsu(values: np.ndarray, bins: int = 256) -> float:
    """Otsu's threshold of ``values`` (maximum between-class variance of a ``bins`` histogram)."""
    lo, hi = float(values.min()), float(values.max())
    if not hi > lo:
        return hi
    hist, edges = np.histogram(values, bins=bins, range=(lo, hi))
    p = hist.astype(np.float64) / hist.sum()
    centres = 0.5 * (edges[:-1] + edges[1:])
    w0 = np.cumsum(p)
    mu = np.cumsum(p * centres)
    w1 = 1.0 - w0
    with np.errstate(divide="ignore", invalid="ignore"):
        between = (mu[-1] * w0 - mu) ** 2 / (w0 * w1)
    between[~np.isfinite(between)] = -1.0
    return float(edges[int(np.argmax(between)) + 1])


def _rgb_float(rgb) -> np.ndarray:
    a = np.asarray(rgb)
    if a.ndim == 2:
        a = a[..., None]
    if a.ndim != 3 or a.shape[2] not in (1, 3) or a.shape[0] < 2 or a.shape[1] < 2:
        raise ValueError(f"auto_mask expects an (H, W, 3) or (H, W) image of at least 2 × 2 px, got shape {a.shape}")
    return a.astype(np.float32)


def auto_mask(rgb, options: MaskOptions | None = None) -> np.ndarray:
    """Automatic background mask of a photo of an object on a uniform or dark background.

    The steps, the parameters and the rule for a photo without an object are in the module
    docstring.

    Parameters
    ----------
    rgb : numpy.ndarray
        ``(H, W, 3)`` uint8 (0–255) photo (``(H, W)`` grey accepted), full resolution.
    options : MaskOptions, optional
        Only the parameters are used here (not ``mode``).

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` bool, True = object; all False when no object is found.

    Raises
    ------
    InputError
        Bad options (``<mask options>: field: problem``).
    ValueError
        ``rgb`` is not an image array (a programming error).
    """
    from scipy import ndimage
    opt = (options if options is not None else MaskOptions()).validate()
    img = _rgb_float(rgb)
    H, W, C = img.shape
    if opt.smooth_px > 0:
        img = np.stack([ndimage.gaussian_filter(img[..., c], opt.smooth_px, mode="nearest") for c in range(C)], -1)
    b = max(1, int(round(opt.border_fraction * min(H, W))))
    border = np.zeros((H, W), dtype=bool)
    border[:b], border[-b:], border[:, :b], border[:, -b:] = True, True, True, True
    bg = np.median(img[border], axis=0)
    dist = np.sqrt(np.sum((img - bg) ** 2, axis=2))
    if opt.threshold is not None:
        t = float(opt.threshold)
    else:
        db = dist[border]
        med = float(np.median(db))
        noise = med + opt.noise_factor * 1.4826 * float(np.median(np.abs(db - med)))
        t = max(_otsu(dist), noise)
    fg = dist > t
    fg = _dilate(_erode(fg, opt.open_px), opt.open_px)      # opening
    fg = _erode(_dilate(fg, opt.close_px), opt.close_px)    # closing
    labels, n = ndimage.label(fg, structure=np.ones((3, 3), dtype=bool))
    if n == 0:
        return np.zeros((H, W), dtype=bool)
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    sizes[0] = 0
    keep = sizes >= opt.min_object_fraction * H * W
    keep[0] = False
    if not keep.any():
        return np.zeros((H, W), dtype=bool)
    mask = keep[labels]
    if opt.fill_holes:
        holes = ndimage.binary_fill_holes(mask) & ~mask
        if opt.max_hole_fraction is not None and holes.any():
            hl, nh = ndimage.label(holes)
            hs = np.bincount(hl.ravel(), minlength=nh + 1)
            small = hs <= opt.max_hole_fraction * H * W
            small[0] = False
            holes = small[hl]
        mask = mask | holes
    return _dilate(mask, opt.margin_px)
