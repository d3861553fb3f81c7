"""Options of structure from motion (:func:`engine.sfm.reconstruction.run_sfm`): the one table of
its defaults.

This module is light on purpose (no pycolmap, no scipy): front ends read the defaults and the
choices of their widgets from :class:`SfMOptions` and the enums here (``pglab sfm`` argparse,
the add-on's operator properties, the sample pipeline, the benchmarks) without importing the
SfM machinery.  The helpers of the options contract are :mod:`engine.options`.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from ..adjustment.bundle.options import RobustLoss, check_io_names
from ..io.masks import MaskMode
from ..options import check, enum_option, is_int, is_real, option_default

__all__ = ["SfMOptions", "Matcher", "CameraModel", "SfMDatum", "PrincipalPoint", "ROBUST_LOSSES", "MaskMode", "option_default",
           "PP_SIGMA_REL", "PP_MAX_CORRELATION"]

#: ``principal_point="auto"``: cx, cy are estimated when their σ in a trial adjustment is at most
#: this fraction of the larger image side …
PP_SIGMA_REL = 0.0025
#: … and no correlation of cx or cy with another calibration parameter exceeds this
PP_MAX_CORRELATION = 0.95

#: owner of the errors of :meth:`SfMOptions.validate` (``<options>: field: problem``)
_OWNER = "options"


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


class PrincipalPoint(StrEnum):
    """Whether the final bundle of :func:`run_sfm` estimates the principal point (cx, cy)."""

    AUTO = "auto"          #: when a trial adjustment shows that the block determines it (docs/sfm.md)
    ESTIMATE = "estimate"  #: always (added to ``self_calibrate``)
    FIXED = "fixed"        #: never (held at COLMAP's value, the image centre)


#: robust losses of the bundle (``SfMOptions.robust``, ``BundleOptions.robust``): the bundle's enum
ROBUST_LOSSES = RobustLoss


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
    principal_point : PrincipalPoint
        ``auto``: after the bundle with ``self_calibrate``, a trial bundle also estimates cx, cy;
        it is kept when every camera's σ(cx), σ(cy) ≤ :data:`PP_SIGMA_REL` × its larger side and
        no correlation of cx or cy with another calibration parameter exceeds
        :data:`PP_MAX_CORRELATION` (``SfMResult.stats["principal_point"]`` says which and why).
        ``estimate`` always adds cx, cy; ``fixed`` never (unless ``self_calibrate`` names them).
    recover : bool
        After mapping, merge COLMAP's secondary models into the largest and resect the photos
        still left out (:mod:`engine.sfm.recovery`).
    recover_min_inliers : int
        RANSAC inliers a left-out photo needs to be registered by resection.
    recover_max_error_px : float
        RANSAC threshold of that resection (px).
    datum : SfMDatum
        Datum of the final bundle (the SfM frame has no external reference).
    image_sigma_px : float
        A-priori σ of a keypoint (px).
    robust : RobustLoss
        Robust loss of our bundle (:class:`engine.adjustment.bundle.RobustLoss`).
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
    masks : MaskMode
        Masks of the feature extraction (no SIFT features in the background): ``none``;
        ``files`` (default): the user's mask beside each photo (``<photo>.mask.png`` or ODM's
        ``<stem>_mask.<ext>``, :func:`engine.io.masks.find_mask`) where one exists; ``auto``: that
        file, else ``auto_masker(photo path)``.  The masks are written as COLMAP mask PNGs into
        ``<work_dir>/masks`` (never beside the photos).
    auto_masker : callable or None
        ``auto_masker(photo path) -> (H, W) bool`` automatic mask, required by ``masks="auto"``
        (front ends pass :func:`engine.workflows.photos.auto_masker` of their
        :class:`engine.surface.masks.MaskOptions`).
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
    principal_point: PrincipalPoint = PrincipalPoint.AUTO  # estimate cx, cy when the block determines them
    recover: bool = True                    # merge secondary models, resect the photos left out
    recover_min_inliers: int = 12           # RANSAC inliers needed to register a left-out photo
    recover_max_error_px: float = 4.0       # px, RANSAC threshold of that resection
    datum: SfMDatum = SfMDatum.FREE         # datum of our bundle
    image_sigma_px: float = 1.0             # px, a-priori σ of a keypoint
    robust: RobustLoss = RobustLoss.NONE    # robust loss of our bundle
    run_bundle: bool = True                 # run our bundle after mapping
    seed: int = 0                           # COLMAP random seed (reproducible runs)
    mapping_attempts: int = 8               # unseeded mapping retries while < half the photos register
    min_ray_angle_deg: float = 0.5          # deg, tie points with a smaller ray spread are dropped
    masks: MaskMode = MaskMode.FILES        # feature masks: none | files (<photo>.mask.png) | auto
    auto_masker: object = None              # photo path -> (H, W) bool, the automatic masks of masks="auto"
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
        o = _OWNER
        check(is_int(self.max_image_size) and (self.max_image_size == -1 or self.max_image_size > 0), o,
              "max_image_size", f"must be a positive number of pixels or -1 (full size), got {self.max_image_size!r}")
        check(is_int(self.max_num_features) and self.max_num_features >= 1, o, "max_num_features",
              f"must be a positive integer, got {self.max_num_features!r}")
        self.matcher = enum_option(Matcher, self.matcher, o, "matcher")
        check(is_int(self.sequential_overlap) and self.sequential_overlap >= 1, o, "sequential_overlap",
              f"must be a positive integer, got {self.sequential_overlap!r}")
        self.camera_model = enum_option(CameraModel, self.camera_model, o, "camera_model")
        check(self.single_camera is None or isinstance(self.single_camera, bool), o, "single_camera",
              f"must be True, False or None, got {self.single_camera!r}")
        check(is_int(self.num_threads) and (self.num_threads == -1 or self.num_threads > 0), o, "num_threads",
              f"must be a positive integer or -1 (all cores), got {self.num_threads!r}")
        check_io_names(self.self_calibrate, o, "self_calibrate")
        self.self_calibrate = tuple(self.self_calibrate)
        self.principal_point = enum_option(PrincipalPoint, self.principal_point, o, "principal_point")
        check(isinstance(self.recover, bool), o, "recover", f"must be True or False, got {self.recover!r}")
        check(is_int(self.recover_min_inliers) and self.recover_min_inliers >= 4, o, "recover_min_inliers",
              f"must be an integer ≥ 4, got {self.recover_min_inliers!r}")
        check(is_real(self.recover_max_error_px) and self.recover_max_error_px > 0, o, "recover_max_error_px",
              f"must be a positive number of pixels, got {self.recover_max_error_px!r}")
        self.datum = enum_option(SfMDatum, self.datum, o, "datum")
        check(is_real(self.image_sigma_px) and self.image_sigma_px > 0, o, "image_sigma_px",
              f"must be a positive number of pixels, got {self.image_sigma_px!r}")
        self.robust = enum_option(RobustLoss, self.robust, o, "robust")
        check(is_int(self.seed), o, "seed", f"must be an integer, got {self.seed!r}")
        check(is_int(self.mapping_attempts) and self.mapping_attempts >= 1, o, "mapping_attempts",
              f"must be a positive integer, got {self.mapping_attempts!r}")
        check(is_real(self.min_ray_angle_deg) and self.min_ray_angle_deg >= 0, o, "min_ray_angle_deg",
              f"must be ≥ 0 degrees, got {self.min_ray_angle_deg!r}")
        self.masks = enum_option(MaskMode, self.masks, o, "masks")
        check(self.auto_masker is None or callable(self.auto_masker), o, "auto_masker",
              "must be a callable auto_masker(photo path) -> (H, W) bool or None")
        check(self.masks != MaskMode.AUTO or self.auto_masker is not None, o, "auto_masker",
              "masks='auto' needs an auto_masker (engine.workflows.photos.auto_masker(MaskOptions(...)))")
        check(self.progress is None or callable(self.progress), o, "progress",
              "must be a callable progress(fraction, message) or None")
        return self
