"""``pglab mesh`` and ``pglab texture``: dense cloud → mesh → UV atlas → texture → OBJ/GLB/PLY.

``pglab mesh PROJECT [--cloud PROJECT/dense/fused.ply] [--profile standard] [--faces N] [--out PROJECT/mesh]
[--roi X0,Y0,Z0,X1,Y1,Z1 | --roi-from control|sparse [--roi-margin M]] [--density-fraction F]
[--max-edge-factor F] [--min-component F] [--max-hole-edges N]``
    Poisson mesh of the fused cloud, cleaned and decimated (:func:`engine.surface.mesh.mesh_from_cloud`);
    writes ``OUT/mesh.ply`` (double coordinates, vertex colours) and ``OUT/mesh_stats.json``
    (faces removed by every cleaning step, components, open boundary, area, holes filled and
    the distances mesh ↔ cloud), and prints those numbers.
    With ``--dsm DSM.tif [--dsm-step K]`` the 2.5D mesh of a height grid instead
    (:func:`engine.surface.mesh.mesh_from_dem`).

``pglab texture PROJECT [--mesh PROJECT/mesh/mesh.ply] [--profile standard] [--size 4096]
[--image-dir DIR] [--out PROJECT/texture] [--formats obj,glb,ply] [--origin auto|none|float32|X,Y,Z]``
    UV atlas (xatlas), texture baked from the project's oriented photos (found where
    ``images.csv`` says, :mod:`engine.workflows.photos`; ``--image-dir`` only to override)
    (:func:`engine.surface.texture.bake_texture`) and exports (:mod:`engine.io.mesh_export`);
    writes ``OUT/model.{obj,mtl,png,glb,ply}``, one origin side-car per model file
    ``OUT/model.<format>.json`` (:mod:`engine.io.sidecar`) and ``OUT/texture_stats.json``
    (with the mesh report of the textured mesh, :func:`engine.surface.quality.mesh_report`).

The work is :mod:`engine.workflows.surface` (stage functions, profiles); this module parses
and prints.  Progress lines go to stderr (``[mesh] 42% message``) unless ``--quiet``.
"""
from __future__ import annotations

import json
import os
import sys

from ..errors import InputError
from ..progress import StageMeter
from ._common import (FRACTION, NONNEGATIVE, POSITIVE, POSITIVE_INT, add_in_place_argument, arg_error, guard_outputs,
                      guard_photo_folders, integer, real, real_list, stage_error, write_json as _write_json)

__all__ = ["add_commands", "cmd_mesh", "cmd_texture", "mesh_options", "texture_options"]


def _progress(tag, quiet):
    if quiet:
        return None

    def cb(frac, msg):
        print(f"[{tag}] {100.0 * frac:5.1f}% {msg}", file=sys.stderr, flush=True)
        return None

    return cb


def _mesh_from_dsm(a):
    from ..io.ply import write_mesh_ply
    from ..io.raster import read_geotiff
    from ..surface.mesh import decimate, mesh_from_dem

    if not os.path.isfile(a.dsm):
        raise InputError(a.dsm, None, "dsm", "file not found")
    opt = mesh_options(a)
    out = a.out or os.path.join(a.project, "mesh")
    guard_outputs(a, folders=[(out, "--out")], inputs=[a.project, a.dsm])
    dem, _ = read_geotiff(a.dsm, as_dem=True)
    usage = {}
    with StageMeter(usage):
        try:
            res = mesh_from_dem(dem, step=a.dsm_step, max_faces=opt.mesh.max_faces)
        except InputError as e:
            raise stage_error(e, _MESH_FLAGS) from None
        n0 = len(res.faces)
        faces = opt.mesh.target_faces
        if faces and n0 > faces:
            res.mesh = decimate(res.mesh, faces)
    mesh_path = os.path.join(out, "mesh.ply")
    write_mesh_ply(mesh_path, res.vertices, res.faces, comments=[f"2.5D mesh of {os.path.basename(a.dsm)}"])
    d = res.to_dict()
    d.update({"dsm": a.dsm, "mesh": mesh_path, "faces_before_decimation": n0, "usage": {"mesh": usage}})
    _write_json(os.path.join(out, "mesh_stats.json"), d, strict=True)
    print(f"2.5D mesh of {a.dsm}: {d['vertices']} vertices, {d['faces']} faces")
    print(f"wrote {mesh_path}")
    return d


def mesh_options(a):
    """The :class:`~engine.workflows.surface.SurfaceOptions` of ``pglab mesh``'s arguments (the
    profile's settings where a flag is not given; ``--faces 0`` keeps every face)."""
    from ..workflows.surface import SurfaceOptions
    try:
        opt = SurfaceOptions.from_profile(a.profile, target_faces=a.faces if a.faces else None,
                                          octree_depth=a.depth, mesh_voxel=a.voxel)
        if a.faces == 0:
            opt.mesh.target_faces = None
        opt.mesh.trim_factor, opt.mesh.num_threads, opt.mesh.max_faces = a.trim, a.threads, a.max_faces
        for flag, name in _CLEAN_FLAGS.items():   # None = the engine's default
            v = getattr(a, flag, None)
            if v is not None:
                setattr(opt.mesh, name, v)
        if getattr(a, "max_edge_factor", None) == 0:
            opt.mesh.max_edge_factor = None
        if getattr(a, "roi", None) is not None:
            opt.mesh.roi = (tuple(a.roi[:3]), tuple(a.roi[3:]))
        opt.validate()
    except InputError as e:
        raise stage_error(e, _MESH_FLAGS) from None
    return opt


#: MeshOptions / SurfaceOptions field → the ``pglab mesh`` option that sets it (for error messages)
_MESH_FLAGS = {"target_faces": "--faces", "depth": "--depth", "octree_depth": "--depth", "voxel_size": "--voxel",
               "mesh_voxel": "--voxel", "trim_factor": "--trim", "num_threads": "--threads", "max_faces": "--max-faces",
               "step": "--dsm-step", "profile": "--profile", "roi": "--roi", "source": "--roi-from",
               "margin": "--roi-margin", "density_fraction": "--density-fraction",
               "min_density_fraction": "--density-fraction", "max_edge_factor": "--max-edge-factor",
               "min_component_of_largest": "--min-component", "max_hole_edges": "--max-hole-edges"}
#: ``pglab mesh`` argument → the MeshOptions field it sets (None: the engine's default)
_CLEAN_FLAGS = {"density_fraction": "min_density_fraction", "max_edge_factor": "max_edge_factor",
                "min_component": "min_component_of_largest", "max_hole_edges": "max_hole_edges"}


def cmd_mesh(a):
    from ..io.ply import read_ply, write_mesh_ply
    from ..surface.mesh import mesh_summary
    from ..workflows.surface import mesh_stage

    if a.dsm:
        return _mesh_from_dsm(a)
    cloud_path = a.cloud or os.path.join(a.project, "dense", "fused.ply")
    if not os.path.isfile(cloud_path):
        raise InputError(cloud_path, None, "cloud", "point cloud not found (run pglab dense first or give --cloud)")
    out = a.out or os.path.join(a.project, "mesh")
    opt = mesh_options(a)
    if a.roi_from:
        if a.roi is not None:
            raise arg_error("--roi-from", "give either --roi or --roi-from")
        from ..io.project_csv import read_project
        from ..surface.mesh_clean import roi_from_project
        try:
            opt.mesh.roi = roi_from_project(read_project(a.project), a.roi_from, a.roi_margin)
        except InputError as e:
            raise stage_error(e, _MESH_FLAGS) from None
    guard_outputs(a, folders=[(out, "--out")], files=[(os.path.join(out, "mesh.ply"), "--out")],
                  inputs=[a.project, cloud_path])
    prog = _progress("mesh", a.quiet)
    cloud = read_ply(cloud_path)
    if prog:
        prog(0.0, f"read {len(cloud)} points from {cloud_path}")
    usage = {}
    res = mesh_stage(cloud, opt, progress=prog, usage=usage)
    mesh_path = os.path.join(out, "mesh.ply")
    write_mesh_ply(mesh_path, res.vertices, res.faces, colors=res.vertex_colors,
                   comments=[f"Poisson mesh of {os.path.basename(cloud_path)}"])
    d = res.to_dict()
    d.update({"cloud": cloud_path, "mesh": mesh_path, "options": opt.mesh.to_dict(), "usage": {"mesh": usage}})
    _write_json(os.path.join(out, "mesh_stats.json"), d, strict=True)
    print(f"mesh: {d['vertices']} vertices, {d['faces']} faces (Poisson depth {d['depth']}, "
          f"{d['faces_poisson']} faces before cleaning) in {d['time_total_s']:.1f} s")
    for line in mesh_summary(d):
        print(line)
    print(f"wrote {mesh_path}")
    return d


#: SurfaceOptions field → the ``pglab texture`` option that sets it (for error messages)
_TEXTURE_FLAGS = {"texture_size": "--size", "formats": "--formats", "origin": "--origin", "padding": "--padding",
                  "texture_photo_max_side": "--max-image-side", "max_texture_pixels": "--max-pixels",
                  "uv_padding": "--uv-padding", "profile": "--profile", "mode": "--masks"}


def texture_options(a):
    """The :class:`~engine.workflows.surface.SurfaceOptions` of ``pglab texture``'s arguments (the
    profile's settings where a flag is not given); a bad value names the command-line option."""
    from ..workflows.surface import SurfaceOptions
    try:
        opt = SurfaceOptions.from_profile(a.profile, texture_size=a.size, texture_photo_max_side=a.max_image_side,
                                          uv_padding=a.uv_padding)
        opt.texture.padding = a.padding
        opt.export.formats = tuple(f.strip().lower() for f in a.formats.split(",") if f.strip())
        opt.export.origin = a.origin
        opt.max_texture_pixels = a.max_pixels
        opt.masks.mode = a.masks
        opt.validate()
    except InputError as e:  # name the command-line option
        raise stage_error(e, _TEXTURE_FLAGS) from None
    return opt


def cmd_texture(a):
    import trimesh

    from ..io.ply import read_mesh_ply
    from ..io.project_csv import read_project
    from ..workflows.photos import Photos
    from ..workflows.surface import export_stage, texture_stage, uv_stage

    mesh_path = a.mesh or os.path.join(a.project, "mesh", "mesh.ply")
    if not os.path.isfile(mesh_path):
        raise InputError(mesh_path, None, "mesh", "mesh not found (run pglab mesh first or give --mesh)")
    opt = texture_options(a)
    out = a.out or os.path.join(a.project, "texture")
    guard_outputs(a, folders=[(out, "--out")], inputs=[a.project, mesh_path, a.image_dir],
                  files=[(os.path.join(out, f"{opt.export.name}.{f}"), "--out") for f in opt.export.formats])
    prog = _progress("texture", a.quiet)
    project = read_project(a.project)
    guard_photo_folders(a, project, out)
    views = [i for i, im in project.images.items() if im.oriented]
    if not views:
        raise InputError(os.path.join(a.project, "images.csv"), None, "images", "no oriented image in the project")
    photos = Photos(project, a.image_dir)
    photos.paths(views)  # every photo found before the long work starts
    pm = read_mesh_ply(mesh_path)
    mesh = trimesh.Trimesh(pm.vertices, pm.faces, process=False)
    if prog:
        prog(0.0, f"read {len(pm.vertices)} vertices, {len(pm.faces)} faces from {mesh_path}")
    usage = {"uv": {}, "texture": {}, "export": {}}
    mesh_uv, _ = uv_stage(mesh, opt, progress=prog, usage=usage["uv"])
    res = texture_stage(mesh_uv, project, photos, opt, progress=prog, image_ids=views, usage=usage["texture"])
    files = export_stage(out, mesh_uv, res.texture, opt, usage=usage["export"])
    d = res.to_dict()
    from ..surface.mesh import mesh_report_line
    from ..surface.quality import mesh_report
    d.update({"mesh": mesh_path, "files": files, "atlas": {k: v for k, v in mesh_uv.metadata.items()
                                                            if k.startswith("atlas")}, "usage": usage,
              "mesh_report": mesh_report(pm.vertices, pm.faces)})
    _write_json(os.path.join(out, "texture_stats.json"), d, strict=True)
    S = opt.texture_size
    print(f"texture {S}×{S}: {d['faces_textured']} of {d['faces']} faces textured from "
          f"{len(views)} images, {d['seam_edges']} seam edges, {d['time_total_s']:.1f} s")
    print(f"  mesh: {mesh_report_line(d['mesh_report'])}")
    for fmt, paths in files.items():
        print(f"wrote {', '.join(paths)}")
        print(_origin_line(paths, fmt))
    return json.loads(json.dumps(d, default=float))


def _origin_line(paths, fmt) -> str:
    """What the origin side-car of one format's model file says, for the user (the rule of
    :mod:`engine.io.sidecar`: world = file + origin)."""
    from ..io.sidecar import read_origin_sidecar
    model = next((p for p in paths if p.endswith("." + str(fmt))), None)
    if model is None:
        return f"  {fmt}: no origin side-car"
    sc = read_origin_sidecar(model)
    if sc.world_coordinates:
        return f"  {sc.file}: world coordinates (origin 0, {sc.file}.json)"
    X, Y, Z = sc.origin
    return f"  {sc.file}: world = file + ({X:.3f}, {Y:.3f}, {Z:.3f}) {sc.units} ({sc.file}.json)"


def add_commands(add):
    from ..options import choices, param_default
    from ..surface.mesh import MeshOptions, mesh_from_dem
    from ..surface.mesh_clean import ROI_MARGIN_FRACTION, SPARSE_PERCENTILES, RoiSource
    from ..surface.texture import TextureOptions
    from ..workflows.surface import MAX_TEXTURE_PIXELS, ExportFormat, ExportOptions, OriginMode
    from .dense import add_masks_argument, add_profile_argument, profile_help
    m, t, e = MeshOptions(), TextureOptions(), ExportOptions()
    p = add("mesh", cmd_mesh, "Poisson mesh of the dense cloud, cleaned and decimated")
    p.add_argument("project")
    p.add_argument("--cloud", help="point cloud PLY with normals (default PROJECT/dense/fused.ply)")
    add_profile_argument(p)
    p.add_argument("--faces", type=integer(0), default=None, help=profile_help("target_faces") + "; 0 = keep all")
    p.add_argument("--depth", type=integer(1, 16), default=m.depth,
                   help="Poisson octree depth, 1 to 16 (default: from the point spacing)")
    p.add_argument("--voxel", type=POSITIVE, default=m.voxel_size,
                   help="voxel down-sampling of the cloud before meshing [object units]")
    p.add_argument("--trim", type=POSITIVE, default=m.trim_factor,
                   help="remove faces farther than TRIM × spacing from the points")
    p.add_argument("--threads", type=integer(-1, 1024), default=m.num_threads, help="Poisson threads (-1 = all)")
    p.add_argument("--max-faces", type=POSITIVE_INT, default=m.max_faces,
                   help=f"largest mesh [faces]: --faces, the Poisson estimate 2·4^depth and the 2.5D mesh are "
                        f"checked before meshing (default {m.max_faces})")
    p.add_argument("--roi", type=real_list(6), default=None, metavar="X0,Y0,Z0,X1,Y1,Z1",
                   help="region of interest, a world box: the cloud is cropped to it, faces outside removed")
    p.add_argument("--roi-from", choices=choices(RoiSource), default=None,
                   help="region of interest = the extent of the project's control + check points, or the robust "
                        f"extent ({SPARSE_PERCENTILES[0]:g}-{SPARSE_PERCENTILES[1]:g} %%) of its sparse points")
    p.add_argument("--roi-margin", type=NONNEGATIVE, default=None,
                   help=f"margin of --roi-from [object units] (default {ROI_MARGIN_FRACTION:g} × the largest side)")
    p.add_argument("--density-fraction", type=real(0, 1), default=None,
                   help="density trim: remove faces with fewer points around them than this × the median "
                        f"(0 = off; default {m.min_density_fraction:g})")
    p.add_argument("--max-edge-factor", type=real(0), default=None,
                   help=f"flaps: remove faces with an edge longer than this × the median edge (0 = off; default "
                        f"{m.max_edge_factor:g})")
    p.add_argument("--min-component", type=FRACTION, default=None,
                   help=f"remove components smaller than this fraction of the largest (default "
                        f"{m.min_component_of_largest:g})")
    p.add_argument("--max-hole-edges", type=integer(0), default=None,
                   help=f"fill holes of at most this many boundary edges (0 = none; default {m.max_hole_edges})")
    p.add_argument("--dsm", help="instead of the cloud: 2.5D mesh of this DSM/DEM GeoTIFF")
    p.add_argument("--dsm-step", type=POSITIVE_INT, default=param_default(mesh_from_dem, "step"),
                   help="DSM cells per mesh vertex step")
    p.add_argument("--out", help="output folder (default PROJECT/mesh; a non-empty one needs --overwrite)")
    add_in_place_argument(p)
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p = add("texture", cmd_texture, "UV atlas + texture from the oriented photos + OBJ/GLB/PLY export")
    p.add_argument("project")
    p.add_argument("--mesh", help="mesh PLY (default PROJECT/mesh/mesh.ply)")
    add_profile_argument(p)
    add_masks_argument(p)
    p.add_argument("--size", type=integer(8, 65536), default=None, help=profile_help("texture_size"))
    p.add_argument("--max-pixels", type=POSITIVE_INT, default=MAX_TEXTURE_PIXELS,
                   help=f"largest texture [texels, side²]; a larger --size is refused before the atlas is made "
                        f"(default {MAX_TEXTURE_PIXELS} = 8192²)")
    p.add_argument("--image-dir", help="photo folder tried first (default: where images.csv says)")
    p.add_argument("--max-image-side", type=POSITIVE_INT, default=None, help="downscale photos to this longest side")
    p.add_argument("--padding", type=integer(0, 4096), default=t.padding, help="texels of chart dilation, ≥ 0")
    p.add_argument("--uv-padding", type=integer(0, 1024), default=None,
                   help="texels between UV charts (default max(2, size // 1024 + 1))")
    p.add_argument("--out", help="output folder (default PROJECT/texture; a non-empty one needs --overwrite)")
    add_in_place_argument(p)
    p.add_argument("--formats", default=",".join(map(str, e.formats)),
                   help=f"comma-separated: {', '.join(ExportFormat)}")
    p.add_argument("--origin", default=str(e.origin),
                   help=f"origin offset of the exported vertices: {', '.join(OriginMode)} or X,Y,Z")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
