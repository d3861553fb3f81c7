"""Options of structure from motion (:func:`engine.sfm.reconstruction.run_sfm`): the one table of
its defaults.

This module is light on purpose (no numpy, no pycolmap): front ends read the defaults and the
choices of their widgets from :class:`SfMOptions` and the enums here (``pglab sfm`` argparse,
the add-on's operator properties, the sample pipeline, the benchmarks) without importing the
SfM machinery.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from enum import StrEnum

from ..errors import InputError

__all__ = ["SfMOptions", "Matcher", "CameraModel", "SfMDatum", "ROBUST_LOSSES", "option_default", "options_error",
           "enum_option"]


class Matcher(StrEnum):
    """Which image pairs are matched."""

    EXHAUSTIVE = "exhaustive"  #: all pairs
    SEQUENTIAL = "sequential"  #: each image with its ``sequential_overlap`` successors (file-name order)


class CameraModel(StrEnum):
    """COLMAP camera model used while mapping (each converts exactly to the engine camera,
    :data:`engine.io.colmap_text.COLMAP_MODELS`)."""

    SIMPLE_RADIAL = "SIMPLE_RADIAL"
    RADIAL = "RADIAL"
    OPENCV = "OPENCV"
    FULL_OPENCV = "FULL_OPENCV"
    SIMPLE_PINHOLE = "SIMPLE_PINHOLE"
    PINHOLE = "PINHOLE"


class SfMDatum(StrEnum):
    """Datum of the final bundle of :func:`run_sfm` (the SfM frame has no external reference)."""

    FREE = "free"                #: inner constraints (free network)
    FIXED_IMAGE = "fixed_image"  #: the first image held fixed


#: robust losses of the bundle (``BundleOptions.robust``)
ROBUST_LOSSES = ("none", "huber", "cauchy")


def option_default(cls, name: str):
    """The default of field ``name`` of the dataclass ``cls`` (also for ``default_factory`` fields).

    Front ends take their widget defaults from here, never from copies.
    """
    for f in dataclasses.fields(cls):
        if f.name == name:
            if f.default is not dataclasses.MISSING:
                return f.default
            if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
                return f.default_factory()  # type: ignore[misc]
            raise KeyError(f"{cls.__name__}.{name} has no default")
    raise KeyError(f"{cls.__name__} has no field {name!r}")


def options_error(field: str, problem: str) -> InputError:
    """The error of a bad option: ``InputError("<options>", None, field, problem)``."""
    return InputError("<options>", None, field, problem)


def enum_option(enum, value, field: str):
    """``enum(value)``, or the :func:`options_error` of ``field`` listing the choices."""
    try:
        return enum(value)
    except ValueError:
        raise options_error(field, f"unknown value {value!r} (one of {', '.join(m.value for m in enum)})") from None


@dataclass
class SfMOptions:
    """Options of :func:`engine.sfm.reconstruction.run_sfm` (call :meth:`validate` to check them).

    Attributes
    ----------
    max_image_size : int
        SIFT runs on images downscaled to at most this many pixels on the larger side
        (coordinates are scaled back to full resolution).  ``-1`` = full resolution.
    max_num_features : int
        Maximum number of SIFT features per image.
    matcher : Matcher
        All pairs, or each image with its ``sequential_overlap`` successors (file-name order).
    sequential_overlap : int
    camera_model : CameraModel
        COLMAP model used during mapping (all convert exactly to the engine camera).
    single_camera : bool or None
        One camera for all images (same device and size).  None = automatic: single when all
        images have the same size and the same EXIF Make/Model.
    num_threads : int
        Threads for COLMAP (−1 = all cores).
    self_calibrate : tuple of str
        IO parameters estimated by our bundle (names of :data:`engine.geometry.camera.IO_PARAMS`).
    datum : SfMDatum
        Datum of the final bundle (the SfM frame has no external reference).
    image_sigma_px : float
        A-priori σ of a keypoint (px).
    robust : {"none", "huber", "cauchy"}
        Robust loss of our bundle.
    run_bundle : bool
        Run our bundle after mapping (False: keep COLMAP's values).
    seed : int
        Random seed for COLMAP's RANSAC / mapper (reproducible runs).
    min_ray_angle_deg : float
        Tie points whose rays all lie within this angle of each other (distant points, tiny
        bases) are dropped before our bundle: their 3×3 normal blocks are near-singular.
    mapping_attempts : int
        Incremental mapping is repeated unseeded (up to this many runs in all) while the largest
        model holds less than half of the images; the largest model is kept.
    progress : callable or None
        ``progress(fraction, message) -> bool``; ``False`` cancels (raises
        :class:`engine.errors.Cancelled`).
    work_dir : str or None
        Folder for the COLMAP database and models; default a temporary folder, removed at the
        end.  A given folder is kept (and must not already hold ``database.db``).
    output_dir : str or None
        If given, the final project is written there (project CSV files, atomically, only on
        success).
    """

    max_image_size: int = 3000              # px, larger image side for SIFT; -1 = full resolution
    max_num_features: int = 8192            # SIFT features per image at most
    matcher: Matcher = Matcher.EXHAUSTIVE   # which pairs are matched
    sequential_overlap: int = 10            # successors matched per image (sequential matcher)
    camera_model: CameraModel = CameraModel.SIMPLE_RADIAL  # COLMAP model while mapping
    single_camera: bool | None = None       # one camera for all photos; None = by size + EXIF device
    num_threads: int = -1                   # COLMAP threads, -1 = all cores
    self_calibrate: tuple = ("f", "k1")     # IO parameters estimated by our bundle
    datum: SfMDatum = SfMDatum.FREE         # datum of our bundle
    image_sigma_px: float = 1.0             # px, a-priori σ of a keypoint
    robust: str = "none"                    # robust loss of our bundle (ROBUST_LOSSES)
    run_bundle: bool = True                 # run our bundle after mapping
    seed: int = 0                           # COLMAP random seed (reproducible runs)
    mapping_attempts: int = 8               # unseeded mapping retries while < half the photos register
    min_ray_angle_deg: float = 0.5          # deg, tie points with a smaller ray spread are dropped
    progress: object = None                 # progress(fraction, message) -> bool; False cancels
    work_dir: str | None = None             # COLMAP work folder (default: a temporary one, removed)
    output_dir: str | None = None           # write the final project here (atomically, on success)

    def validate(self) -> "SfMOptions":
        """Check every field (choices become their enums); returns ``self``.

        Raises
        ------
        InputError
            ``<options>: <field>: <problem>`` for the first bad field.
        """
        from ..geometry.camera import IO_PARAMS

        if not isinstance(self.max_image_size, int) or not (self.max_image_size == -1 or self.max_image_size > 0):
            raise options_error("max_image_size", f"must be a positive number of pixels or -1 (full size), got "
                       f"{self.max_image_size!r}")
        if not isinstance(self.max_num_features, int) or self.max_num_features < 1:
            raise options_error("max_num_features", f"must be a positive integer, got {self.max_num_features!r}")
        self.matcher = enum_option(Matcher, self.matcher, "matcher")
        if not isinstance(self.sequential_overlap, int) or self.sequential_overlap < 1:
            raise options_error("sequential_overlap", f"must be a positive integer, got {self.sequential_overlap!r}")
        self.camera_model = enum_option(CameraModel, self.camera_model, "camera_model")
        if self.single_camera is not None and not isinstance(self.single_camera, bool):
            raise options_error("single_camera", f"must be True, False or None, got {self.single_camera!r}")
        if not isinstance(self.num_threads, int) or not (self.num_threads == -1 or self.num_threads > 0):
            raise options_error("num_threads", f"must be a positive integer or -1 (all cores), got {self.num_threads!r}")
        if isinstance(self.self_calibrate, str):
            raise options_error("self_calibrate", "must be a tuple of IO parameter names, not a string")
        bad = [n for n in self.self_calibrate if n not in IO_PARAMS]
        if bad:
            raise options_error("self_calibrate", f"unknown {', '.join(map(str, bad))} (expected some of "
                       f"{', '.join(IO_PARAMS)})")
        self.self_calibrate = tuple(self.self_calibrate)
        self.datum = enum_option(SfMDatum, self.datum, "datum")
        if not (isinstance(self.image_sigma_px, (int, float)) and self.image_sigma_px > 0):
            raise options_error("image_sigma_px", f"must be a positive number of pixels, got {self.image_sigma_px!r}")
        if self.robust not in ROBUST_LOSSES:
            raise options_error("robust", f"unknown value {self.robust!r} (one of {', '.join(ROBUST_LOSSES)})")
        if not isinstance(self.seed, int):
            raise options_error("seed", f"must be an integer, got {self.seed!r}")
        if not isinstance(self.mapping_attempts, int) or self.mapping_attempts < 1:
            raise options_error("mapping_attempts", f"must be a positive integer, got {self.mapping_attempts!r}")
        if not (isinstance(self.min_ray_angle_deg, (int, float)) and self.min_ray_angle_deg >= 0):
            raise options_error("min_ray_angle_deg", f"must be ≥ 0 degrees, got {self.min_ray_angle_deg!r}")
        if self.progress is not None and not callable(self.progress):
            raise options_error("progress", "must be a callable progress(fraction, message) or None")
        return self
