"""The surface chain: dense cloud → mesh → UV atlas → texture → export, with named profiles.

One chain for every front end (``pglab dense/mesh/texture``, the add-on's Surface section,
the sample pipeline, the Sceaux benchmark): the stage functions :func:`dense_stage`,
:func:`mesh_stage`, :func:`uv_stage`, :func:`texture_stage`, :func:`export_stage` and the
whole chain :func:`build_surface`, all driven by one :class:`SurfaceOptions`; and
:func:`dsm_stage` (:class:`DSMOptions`): the DSM of the dense cloud, optionally the DTM, as
GeoTIFFs (``pglab dense --dsm/--dtm``).

Profiles (docs/mesh_texture.md, "Profiles")
-------------------------------------------
:data:`PROFILES` is the one table of the settings a user picks by quality, in the spirit of
Metashape's Low / Medium / High presets:

==========  ================  ===============  ============  ============
profile     dense image size  pairs per image  mesh faces    texture size
==========  ================  ===============  ============  ============
draft       1000 px           1                50 000        2048
standard    1600 px           2                200 000       4096
high        3200 px           3                1 000 000     8192
==========  ================  ===============  ============  ============

``SurfaceOptions()`` is the ``standard`` profile.  :data:`SETTINGS` names the flat settings
that front ends expose (CLI flags, add-on properties, the sample's ``dataset.json``) and where
each lives in the stage options; :meth:`SurfaceOptions.from_profile` builds options from a
profile plus such settings.

Photos come from :class:`engine.workflows.photos.Photos` (the one lookup rule and loader).
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from ..errors import InputError
from ..options import check, check_positive, enum_option, is_int, is_real, options_error, param_default
from ..progress import StageMeter, report, scaled
from ..surface.dense import DenseOptions
from ..surface.dsm import CellStat, GroundFilterOptions, dsm_from_cloud, dtm_from_dsm
from ..surface.mesh import MeshOptions
from ..surface.masks import MaskOptions
from ..surface.texture import TextureOptions, UVOptions
from .photos import Photos

__all__ = ["Profile", "ExportFormat", "OriginMode", "ExportOptions", "SurfaceOptions", "SurfaceResult",
           "PROFILES", "SETTINGS", "DEFAULT_PROFILE", "STAGES", "dense_stage", "mesh_stage", "uv_stage",
           "texture_stage", "export_stage", "build_surface", "DSMOptions", "DSMResult", "dsm_stage"]


class Profile(StrEnum):
    """Named quality profiles of the surface chain (:data:`PROFILES`)."""

    DRAFT = "draft"          #: quick look: coarse depth maps, light mesh and texture
    STANDARD = "standard"    #: the default
    HIGH = "high"            #: fine depth maps, dense mesh, large texture (slow, memory hungry)


class ExportFormat(StrEnum):
    """Model file formats of :func:`export_stage` (:mod:`engine.io.mesh_export`)."""

    OBJ = "obj"    #: Wavefront OBJ + MTL + PNG texture (text, double precision)
    GLB = "glb"    #: binary glTF 2.0 with the embedded texture (float32 vertices)
    PLY = "ply"    #: binary PLY, double coordinates, per-vertex colours from the texture


class OriginMode(StrEnum):
    """Which origin the exported vertices are relative to (``world = file + origin``)."""

    AUTO = "auto"         #: one round origin near the model centre for every format (+ side-car JSON)
    NONE = "none"         #: world coordinates (a glTF far from 0 is shifted anyway: float32)
    FLOAT32 = "float32"   #: world coordinates in OBJ and PLY, a round origin for the float32 glTF


#: default largest texture [texels]: the ``high`` profile's 8192² (``SurfaceOptions.max_texture_pixels``)
MAX_TEXTURE_PIXELS = 8192 * 8192
#: memory of one texel while baking (RGB, coverage, float accumulators) [bytes], for the estimate
TEXTURE_BYTES_PER_TEXEL = 24

#: default largest DSM/DTM grid [cells] (``DSMOptions.max_cells``; ``pglab dense --max-cells``)
MAX_GRID_CELLS = 250_000_000

#: the profile ``SurfaceOptions()`` stands for
DEFAULT_PROFILE = Profile.STANDARD

#: flat setting name → (stage options attribute of SurfaceOptions or "" for its own field, field, help)
SETTINGS = {
    "dense_image_size": ("dense", "max_image_size", "longest photo side used for dense matching [px]"),
    "pairs_per_image": ("dense", "pairs_per_image", "stereo partners per image"),
    "mesh_voxel": ("mesh", "voxel_size", "voxel size of the cloud before meshing [object units] (None = off)"),
    "target_faces": ("mesh", "target_faces", "face count after decimation (None = keep Poisson's)"),
    "octree_depth": ("mesh", "depth", "Poisson octree depth (None = from the point spacing)"),
    "texture_size": ("", "texture_size", "texture and UV atlas side [texels]"),
    "uv_padding": ("uv", "padding", "texels between UV charts (None = max(2, size // 1024 + 1))"),
    "texture_photo_max_side": ("", "texture_photo_max_side",
                               "photos downscaled to this longest side for texturing [px] (None = full size)"),
    "masks": ("masks", "mode", "background masks of dense matching and texturing: none, files (the user's "
                               "<photo>.mask.png where present), auto (files, else automatic)"),
}

#: the one table of the profiles: setting name → value (settings not named keep their default)
PROFILES = {
    Profile.DRAFT: {"dense_image_size": 1000, "pairs_per_image": 1, "target_faces": 50_000, "texture_size": 2048},
    Profile.STANDARD: {"dense_image_size": 1600, "pairs_per_image": 2, "target_faces": 200_000,
                       "texture_size": 4096},
    Profile.HIGH: {"dense_image_size": 3200, "pairs_per_image": 3, "target_faces": 1_000_000,
                   "texture_size": 8192},
}

#: the stages of :func:`build_surface`, in order
STAGES = ("dense", "mesh", "uv", "texture", "export")


def _profile_fields(stage: str, profile=DEFAULT_PROFILE) -> dict:
    """Field values of one stage's options given by ``profile``."""
    return {SETTINGS[name][1]: v for name, v in PROFILES[Profile(profile)].items() if SETTINGS[name][0] == stage}


def _fail(name: str, problem: str) -> InputError:
    return options_error("surface options", name, problem)


@dataclass
class ExportOptions:
    """Options of :func:`export_stage`."""

    formats: tuple = (ExportFormat.OBJ, ExportFormat.GLB, ExportFormat.PLY)  #: files to write (ExportFormat)
    origin: object = OriginMode.AUTO  #: OriginMode, or (X, Y, Z) / "X,Y,Z" subtracted from every vertex
    name: str = "model"               #: file name stem (``<out>/<name>.<format>``)
    dense_cloud: bool = False         #: also write the dense cloud as ``<out>/dense_cloud.ply``

    def to_dict(self) -> dict:
        o = self.origin
        return {"formats": [str(f) for f in self.formats], "name": self.name, "dense_cloud": self.dense_cloud,
                "origin": str(o) if isinstance(o, str) else [float(v) for v in np.asarray(o, float).ravel()]}

    def validate(self) -> None:
        """Raise ``InputError("<export options>", None, field, problem)`` for a bad value."""
        for f in self.formats:
            if f not in set(ExportFormat):
                raise options_error("export options", "formats",
                                    f"unknown format '{f}' (expected {', '.join(ExportFormat)})")
        if not self.formats:
            raise options_error("export options", "formats", "no format given")
        self.origin_for(ExportFormat.OBJ, np.zeros((1, 3)))
        if not self.name or os.sep in self.name or "/" in self.name:
            raise options_error("export options", "name", f"{self.name!r}: expected a plain file name")

    def origin_for(self, fmt, vertices) -> np.ndarray | None:
        """The origin of one format's file (None = world coordinates) for these vertices."""
        from ..io.mesh_export import resolve_origin
        o = self.origin
        if isinstance(o, str) and o not in set(OriginMode):
            try:
                o = [float(v) for v in o.split(",")]
            except ValueError:
                raise InputError("<export options>", None, "origin",
                                 f"'{self.origin}': expected {', '.join(OriginMode)} or X,Y,Z") from None
        if isinstance(o, str):
            mode = OriginMode(o)
            if mode == OriginMode.NONE or (mode == OriginMode.FLOAT32 and fmt != ExportFormat.GLB):
                return None
            return resolve_origin(vertices, "auto")
        arr = np.asarray(o, float).reshape(-1)
        if arr.shape != (3,) or not np.all(np.isfinite(arr)):
            raise InputError("<export options>", None, "origin", f"{self.origin!r}: expected three finite numbers")
        return arr


@dataclass
class SurfaceOptions:
    """Everything the surface chain needs, one options object per stage (``SurfaceOptions()`` =
    the ``standard`` profile; build others with :meth:`from_profile`)."""

    #: dense matching and depth-map fusion (:class:`engine.surface.dense.DenseOptions`)
    dense: DenseOptions = field(default_factory=lambda: DenseOptions(**_profile_fields("dense")))
    #: Poisson meshing, trimming, decimation (:class:`engine.surface.mesh.MeshOptions`)
    mesh: MeshOptions = field(default_factory=lambda: MeshOptions(**_profile_fields("mesh")))
    #: UV atlas (:class:`engine.surface.texture.UVOptions`)
    uv: UVOptions = field(default_factory=lambda: UVOptions(**_profile_fields("uv")))
    #: texture baking (:class:`engine.surface.texture.TextureOptions`)
    texture: TextureOptions = field(default_factory=lambda: TextureOptions(**_profile_fields("texture")))
    #: model files (:class:`ExportOptions`)
    export: ExportOptions = field(default_factory=ExportOptions)
    #: background masks honoured by dense matching, fusion and texturing
    #: (:class:`engine.surface.masks.MaskOptions`; default: the user's mask files where present)
    masks: MaskOptions = field(default_factory=MaskOptions)
    #: texture and UV atlas side [texels]
    texture_size: int = PROFILES[DEFAULT_PROFILE]["texture_size"]
    #: photos downscaled to this longest side for texturing [px] (None = full size)
    texture_photo_max_side: int | None = None
    #: the profile these options were built from (informative; :meth:`from_profile`)
    profile: Profile = DEFAULT_PROFILE
    #: largest texture allowed [texels] (side²); a larger one is refused before the atlas is made
    max_texture_pixels: int = MAX_TEXTURE_PIXELS

    @classmethod
    def from_profile(cls, profile=DEFAULT_PROFILE, **settings) -> "SurfaceOptions":
        """Options of ``profile`` (:data:`PROFILES`) with :data:`SETTINGS` overrides (None = keep).

        Raises
        ------
        InputError
            Unknown profile or setting name, or a value that fails :meth:`validate`.
        """
        profile = enum_option(Profile, DEFAULT_PROFILE if profile is None else profile, "surface options", "profile")
        opt = cls(profile=profile)
        opt.set(**PROFILES[profile])
        opt.set(**settings)
        opt.validate()
        return opt

    def set(self, **settings) -> "SurfaceOptions":
        """Set :data:`SETTINGS` by name; a value None keeps the current one.  Returns ``self``."""
        for name, value in settings.items():
            if value is not None or name not in SETTINGS:
                self.set_value(name, value)
        return self

    def set_value(self, name: str, value) -> None:
        """Set one :data:`SETTINGS` value (None included: "automatic" / "off" where the field allows it)."""
        if name not in SETTINGS:
            raise _fail(name, f"unknown setting (expected one of {', '.join(SETTINGS)})")
        stage, attr, _ = SETTINGS[name]
        setattr(getattr(self, stage) if stage else self, attr, value)

    def settings(self) -> dict:
        """The current value of every :data:`SETTINGS` name."""
        out = {}
        for name, (stage, attr, _) in SETTINGS.items():
            out[name] = getattr(getattr(self, stage) if stage else self, attr)
        return out

    def validate(self) -> None:
        """Validate every stage; ``InputError(<… options>, None, field, problem)`` names the field."""
        self.dense.validate()
        self.mesh.validate()
        self.uv.validate()
        self.texture.validate()
        self.export.validate()
        self.masks.validate()
        check(is_int(self.max_texture_pixels) and self.max_texture_pixels >= 64, "surface options",
              "max_texture_pixels", f"{self.max_texture_pixels!r}: must be an integer ≥ 64 texels")
        if not (is_int(self.texture_size) and 8 <= self.texture_size <= 65536):
            raise _fail("texture_size", f"{self.texture_size}: must be an integer 8 to 65536 texels")
        n = float(self.texture_size) ** 2
        if n > self.max_texture_pixels:
            raise _fail("texture_size", f"a {self.texture_size} × {self.texture_size} texture has {n:.3g} texels "
                                        f"(about {n * TEXTURE_BYTES_PER_TEXEL / 2 ** 30:.1f} GiB while baking) > "
                                        f"max_texture_pixels {self.max_texture_pixels}: raise the limit to allow it")
        if self.texture_photo_max_side is not None and not (is_int(self.texture_photo_max_side)
                                                            and self.texture_photo_max_side >= 1):
            raise _fail("texture_photo_max_side", f"{self.texture_photo_max_side}: must be ≥ 1 px (or None)")

    def to_dict(self) -> dict:
        return {"profile": str(self.profile), "texture_size": int(self.texture_size),
                "texture_photo_max_side": self.texture_photo_max_side, "dense": self.dense.to_dict(),
                "mesh": self.mesh.to_dict(), "uv": self.uv.to_dict(), "texture": self.texture.to_dict(),
                "export": self.export.to_dict(), "masks": self.masks.to_dict()}


@dataclass
class SurfaceResult:
    """What :func:`build_surface` made (None for a stage that did not run)."""

    options: SurfaceOptions
    dense: object = None      #: engine.surface.dense.DenseResult
    mesh: object = None       #: engine.surface.mesh.MeshResult
    mesh_uv: object = None    #: trimesh.Trimesh with per-vertex UVs
    texture: object = None    #: engine.surface.texture.TextureResult
    files: dict = field(default_factory=dict)    #: {format: [paths]} written by the export
    seconds: dict = field(default_factory=dict)  #: wall time per stage [s]
    #: per stage: {"seconds", "cpu_seconds", "peak_rss_mb", "peak_is_stage_peak", "peak_source"}
    #: (:class:`engine.progress.StageMeter`)
    usage: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        d = {"options": self.options.to_dict(), "seconds": dict(self.seconds), "files": dict(self.files),
             "usage": {k: dict(v) for k, v in self.usage.items()}}
        if self.dense is not None:
            d["dense"] = {"points": int(len(self.dense.cloud)),
                          "pairs": int(sum(1 for p in self.dense.pairs if p.selected)),
                          "depth_maps": int(len(self.dense.depth_maps))}
        if self.mesh is not None:
            d["mesh"] = self.mesh.to_dict()
        if self.mesh_uv is not None:
            d["uv"] = {k: v for k, v in self.mesh_uv.metadata.items() if k.startswith("atlas")}
            d["uv"].update(vertices=int(len(self.mesh_uv.vertices)), faces=int(len(self.mesh_uv.faces)))
        if self.texture is not None:
            d["texture"] = self.texture.to_dict()
        return d


# =============================================================================== stages
def _options(options) -> SurfaceOptions:
    opt = options if options is not None else SurfaceOptions()
    opt.validate()
    return opt


def _masks(photos: Photos, opt: SurfaceOptions):
    """``image id -> (H, W) bool | None`` of :meth:`Photos.mask` (None: masks switched off)."""
    if str(opt.masks.mode) == "none":
        return None
    return lambda iid: photos.mask(iid, opt.masks)


def dense_stage(project, photos: Photos, options: SurfaceOptions | None = None, progress=None, *,
                usage: dict | None = None):
    """Dense cloud of the oriented photos (:func:`engine.surface.dense.dense_reconstruct`).

    The photos are read at full size (the matcher downscales them itself, geometry exact).
    Returns the :class:`~engine.surface.dense.DenseResult`.  ``usage`` (every stage function
    has it): a dict that receives the stage's time and peak memory
    (:meth:`engine.progress.StageMeter.to_dict`).
    """
    from ..surface.dense import dense_reconstruct
    opt = _options(options)
    opt.dense.check_size(project.camera_of(i) for i, im in project.images.items() if im.oriented)
    full = photos.scaled(None) if photos.max_side else photos
    with StageMeter(usage):
        return dense_reconstruct(project, full.rgb, opt.dense, progress=progress, masks=_masks(full, opt))


def mesh_stage(cloud, options: SurfaceOptions | None = None, progress=None, *, usage: dict | None = None):
    """Poisson mesh of a dense cloud (:func:`engine.surface.mesh.mesh_from_cloud`)."""
    from ..surface.mesh import mesh_from_cloud
    opt = _options(options)
    with StageMeter(usage):
        return mesh_from_cloud(cloud, opt.mesh, progress=progress)


def uv_stage(mesh, options: SurfaceOptions | None = None, progress=None, *, usage: dict | None = None):
    """UV atlas of a mesh at the texture size (:func:`engine.surface.texture.uv_atlas`).

    Returns ``(mesh_uv, vmapping)``: the new mesh (vertices split along seams) and the original
    vertex of each of its vertices.
    """
    from ..surface.texture import uv_atlas
    opt = _options(options)
    S = int(opt.texture_size)
    with StageMeter(usage):
        return uv_atlas(mesh, resolution=S, padding=opt.uv.chart_padding(S),
                        max_chart_faces=opt.uv.max_chart_faces, progress=progress)


def texture_stage(mesh_uv, project, photos: Photos, options: SurfaceOptions | None = None, progress=None,
                  image_ids=None, *, usage: dict | None = None):
    """Texture of a UV-mapped mesh from the oriented photos (:func:`engine.surface.texture.bake_texture`).

    ``image_ids``: the photos to bake from (default every oriented image); they are read at
    ``options.texture_photo_max_side``.
    """
    from ..surface.texture import bake_texture
    opt = _options(options)
    src = photos.scaled(opt.texture_photo_max_side)
    ids = [i for i, im in project.images.items() if im.oriented] if image_ids is None else list(image_ids)
    if not ids:
        raise InputError(os.path.join(project.path or "<project>", "images.csv"), None, "images",
                         "no oriented image to texture from")
    with StageMeter(usage):
        images = {}
        for k, iid in enumerate(ids):
            report(progress, 0.1 * k / len(ids), f"reading photo {iid}")
            images[iid] = src.rgb(iid)
        return bake_texture(mesh_uv, project, images, size=int(opt.texture_size), options=opt.texture,
                            progress=scaled(progress, 0.1, 1.0), masks=_masks(photos, opt))


def export_stage(out, mesh_uv, texture, options: SurfaceOptions | None = None, cloud=None, *,
                 usage: dict | None = None) -> dict:
    """Write the textured model into folder ``out`` (:mod:`engine.io.mesh_export`).

    Each model file ``<name>.<format>`` comes with its own origin side-car
    ``<name>.<format>.json`` (:mod:`engine.io.sidecar`) stating that file's origin
    (:meth:`ExportOptions.origin_for`; a glTF far from 0 is shifted even without one).

    Returns ``{format: [paths]}`` (side-cars included; plus ``"dense_cloud"`` with
    ``options.export.dense_cloud`` and a ``cloud``).
    """
    from ..io.mesh_export import export_model
    ex = _options(options).export
    files = {}
    with StageMeter(usage):
        for fmt in ex.formats:
            files.update(export_model(out, mesh_uv, texture, formats=(str(fmt),), name=ex.name,
                                      origin=ex.origin_for(fmt, mesh_uv.vertices)))
        if ex.dense_cloud and cloud is not None:
            from ..io.ply import write_ply
            files["dense_cloud"] = [write_ply(os.path.join(os.fspath(out), "dense_cloud.ply"), cloud)]
    return files


# ========================================================================== DSM / DTM
@dataclass
class DSMOptions:
    """Options of :func:`dsm_stage`: a DSM gridded from the dense cloud, optionally the DTM.

    The defaults of ``stat`` and ``fill_max_cells`` are those of
    :func:`engine.surface.dsm.dsm_from_cloud`; ``ground`` is the ground filter of
    :func:`engine.surface.dsm.dtm_from_dsm`.
    """

    #: cell size [object units]; required (it depends on the object: no default)
    gsd_m: float | None = None
    #: height of a cell from its points
    stat: CellStat = param_default(dsm_from_cloud, "stat")
    #: empty cells within this distance of a filled cell are interpolated [cells]; 0 = none
    fill_max_cells: float = param_default(dsm_from_cloud, "fill_max_cells")
    #: progressive morphological filter of the DTM
    ground: GroundFilterOptions = field(default_factory=GroundFilterOptions)
    #: EPSG code of the GeoTIFFs' CRS (None: no CRS written)
    epsg: int | None = None
    #: largest grid [cells]; the size is estimated from the cloud's extent and a larger grid refused
    max_cells: int = MAX_GRID_CELLS

    def validate(self) -> "DSMOptions":
        """Raise ``InputError("<dsm options>", None, field, problem)`` for a bad value (the
        ground filter's fields by their own names); the choice becomes its enum.  Returns ``self``."""
        owner = "dsm options"
        check_positive(self.gsd_m, owner, "gsd_m", "a DSM needs a cell size: ")
        self.stat = enum_option(CellStat, self.stat, owner, "stat")
        check(is_real(self.fill_max_cells) and self.fill_max_cells >= 0, owner, "fill_max_cells",
              f"{self.fill_max_cells!r}: must be ≥ 0 cells")
        g = self.ground
        check_positive(g.max_window_m, owner, "max_window_m")
        for name in ("dh0", "dh_max"):
            check_positive(getattr(g, name), owner, name)
        check(is_real(g.slope) and math.isfinite(g.slope) and g.slope >= 0, owner, "slope",
              f"{g.slope!r}: must be ≥ 0 (rise / run)")
        check(is_int(g.window_base) and g.window_base >= 2, owner, "window_base",
              f"{g.window_base!r}: must be an integer ≥ 2")
        check(self.epsg is None or (is_int(self.epsg) and self.epsg > 0), owner, "epsg",
              f"{self.epsg!r}: expected a positive EPSG code")
        check(is_int(self.max_cells) and self.max_cells >= 1, owner, "max_cells",
              f"{self.max_cells!r}: must be an integer ≥ 1")
        return self

    def check_size(self, cloud) -> None:
        """Refuse a grid of more than :attr:`max_cells` cells over the extent of ``cloud``
        (``(N, 3)`` or a PointCloud) before it is allocated (``InputError`` naming ``max_cells``)."""
        xyz = np.asarray(getattr(cloud, "xyz", cloud), float).reshape(-1, 3)
        fin = xyz[np.all(np.isfinite(xyz), axis=1)]
        if not len(fin):
            return
        ext = fin[:, :2].max(axis=0) - fin[:, :2].min(axis=0)
        with np.errstate(over="ignore"):
            n = float(np.prod(ext / self.gsd_m + 2.0))
        check(n <= self.max_cells, "dsm options", "max_cells",
              f"a {ext[0]:.4g} × {ext[1]:.4g} grid at cell size {self.gsd_m:g} has {n:.3g} cells "
              f"(about {n * 4 / 2 ** 30:.3g} GiB per float32 band) > {self.max_cells}: raise the cell size or "
              "max_cells")

    def to_dict(self) -> dict:
        return {"gsd_m": self.gsd_m, "stat": str(self.stat), "fill_max_cells": self.fill_max_cells,
                "ground": self.ground.to_dict(), "epsg": self.epsg}


@dataclass
class DSMResult:
    """What :func:`dsm_stage` made."""

    options: DSMOptions           #: the options used (validated)
    dsm: object                   #: engine.geometry.collinearity.DEM of the cloud (NaN = no data)
    dtm: object = None            #: engine.surface.dsm.GroundFilterResult (None: no DTM made)
    dsm_path: str | None = None   #: the DSM GeoTIFF (None: not written)
    dtm_path: str | None = None   #: the DTM GeoTIFF (None: not written)
    files: list = field(default_factory=list)  #: paths written (GeoTIFFs with world files, .prj)
    #: time and peak memory of :func:`dsm_stage` (:meth:`engine.progress.StageMeter.to_dict`)
    usage: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        d = self.dsm
        out = {"dsm": {"path": self.dsm_path, "shape": list(d.z.shape), "gsd": self.options.gsd_m,
                       "x_min": d.x_min, "y_max": d.y_max, "valid_fraction": float(np.isfinite(d.z).mean())},
               "usage": {"dsm": dict(self.usage)}}
        if self.dtm is not None:
            out["dtm"] = {"path": self.dtm_path, **self.dtm.to_dict()}
        return out


def dsm_stage(cloud, options: DSMOptions, dsm_path=None, dtm_path=None, *, dtm: bool = False,
              progress=None) -> DSMResult:
    """DSM of a dense cloud (:func:`engine.surface.dsm.dsm_from_cloud`), optionally the DTM
    (:func:`engine.surface.dsm.dtm_from_dsm`), written as float32 GeoTIFFs (NaN no-data, world
    file, ``.prj`` when the EPSG code has one).

    Parameters
    ----------
    cloud : engine.pointcloud.PointCloud or (N, 3) array
        Object points (X, Y, Z; Z up).
    options : DSMOptions
    dsm_path, dtm_path : str or os.PathLike, optional
        Where to write the DSM / the DTM (a ``dtm_path`` makes the DTM).
    dtm : bool
        Make the DTM also without writing it.
    progress : callable, optional
        :mod:`engine.progress` callback (DSM, DTM, writing); a False return cancels before the
        files are written.

    Returns
    -------
    DSMResult
    """
    from ..io.raster import write_geotiff
    opt = options.validate()
    opt.check_size(cloud)
    usage = {}
    with StageMeter(usage):
        report(progress, 0.0, "DSM")
        dsm = dsm_from_cloud(cloud, opt.gsd_m, stat=opt.stat, fill_max_cells=opt.fill_max_cells)
        res = DSMResult(options=opt, dsm=dsm, dsm_path=None if dsm_path is None else os.fspath(dsm_path),
                        dtm_path=None if dtm_path is None else os.fspath(dtm_path), usage=usage)
        if dtm or dtm_path is not None:
            report(progress, 0.4, "DTM (ground filter)")
            res.dtm = dtm_from_dsm(dsm, opt.ground)
        report(progress, 0.8, "writing")
        for path, model in ((res.dsm_path, dsm), (res.dtm_path, None if res.dtm is None else res.dtm.dtm)):
            if path is not None:
                res.files += write_geotiff(path, model.z.astype(np.float32), model.x_min, model.y_max, model.dx,
                                           model.dy, epsg=opt.epsg, nodata=float("nan"))
        report(progress, 1.0, "DSM done")
    return res


#: share of the whole chain's progress per stage
_WEIGHTS = {"dense": 0.5, "mesh": 0.2, "uv": 0.05, "texture": 0.2, "export": 0.05}


def build_surface(project, options: SurfaceOptions | None = None, out=None, progress=None, *,
                  photos: Photos | None = None, stages=STAGES, texture_images=None) -> SurfaceResult:
    """The whole chain: dense → mesh → UV → texture → export (into ``out``; skipped without).

    Parameters
    ----------
    project : engine.project.Project
        Oriented images with their photos (``Image.file``, :mod:`engine.workflows.photos`).
    options : SurfaceOptions, optional
        Default the ``standard`` profile.
    out : str or os.PathLike, optional
        Folder of the model files.
    progress : callable, optional
        ``progress(fraction, message)`` of the whole chain; False cancels
        (:class:`engine.errors.Cancelled`, nothing written).
    photos : Photos, optional
        The loader (default ``Photos(project)``).
    stages : sequence of str
        The first stages to run, a prefix of :data:`STAGES` (e.g. ``("dense", "mesh")``).
    texture_images : sequence of str, optional
        The image ids the texture is baked from (default every oriented image; the dense cloud
        uses every oriented image in any case).

    Returns
    -------
    SurfaceResult
    """
    opt = _options(options)
    stages = tuple(stages)
    if stages != STAGES[:len(stages)] or not stages:
        raise _fail("stages", f"{stages!r}: expected a non-empty prefix of {STAGES}")
    if out is None and "export" in stages:
        stages = tuple(s for s in stages if s != "export")
    photos = photos if photos is not None else Photos(project)
    total = sum(_WEIGHTS[s] for s in stages)
    res = SurfaceResult(options=opt)
    done = 0.0

    def stage_progress(name):
        lo = done / total
        return scaled(progress, lo, lo + _WEIGHTS[name] / total, f"{name}: ")

    for name in stages:
        t0 = time.perf_counter()
        p = stage_progress(name)
        u = res.usage.setdefault(name, {})
        if name == "dense":
            res.dense = dense_stage(project, photos, opt, p, usage=u)
        elif name == "mesh":
            res.mesh = mesh_stage(res.dense.cloud, opt, p, usage=u)
        elif name == "uv":
            res.mesh_uv, _ = uv_stage(res.mesh.mesh, opt, p, usage=u)
        elif name == "texture":
            res.texture = texture_stage(res.mesh_uv, project, photos, opt, p, image_ids=texture_images, usage=u)
        else:
            report(p, 0.0, f"writing {', '.join(map(str, opt.export.formats))}")
            res.files = export_stage(out, res.mesh_uv, res.texture.texture, opt, cloud=res.dense.cloud, usage=u)
        res.seconds[name] = time.perf_counter() - t0
        done += _WEIGHTS[name]
    report(progress, 1.0, "surface done")
    return res
