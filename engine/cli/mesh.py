"""``pglab mesh`` and ``pglab texture``: dense cloud → mesh → UV atlas → texture → OBJ/GLB/PLY.

``pglab mesh PROJECT [--cloud PROJECT/dense/fused.ply] [--faces N] [--out PROJECT/mesh]``
    Poisson mesh of the fused cloud, cleaned and decimated (:func:`engine.surface.mesh.mesh_from_cloud`);
    writes ``OUT/mesh.ply`` (double coordinates, vertex colours) and ``OUT/mesh_stats.json``.
    With ``--dsm DSM.tif [--dsm-step K]`` the 2.5D mesh of a height grid instead
    (:func:`engine.surface.mesh.mesh_from_dem`).

``pglab texture PROJECT [--mesh PROJECT/mesh/mesh.ply] [--size 4096] [--image-dir DIR]
[--out PROJECT/texture] [--formats obj,glb,ply] [--origin auto|none|X,Y,Z]``
    UV atlas (xatlas), texture baked from the project's oriented photos
    (:func:`engine.surface.texture.bake_texture`) and exports (:mod:`engine.io.mesh_export`);
    writes ``OUT/model.{obj,mtl,png,glb,ply}``, ``OUT/model.origin.json`` and
    ``OUT/texture_stats.json``.

Progress lines go to stderr (``[mesh] 42% message``) unless ``--quiet``.
"""
from __future__ import annotations

import json
import os
import sys

import numpy as np

from ..errors import InputError

__all__ = ["add_commands", "cmd_mesh", "cmd_texture"]


def _progress(tag, quiet):
    if quiet:
        return None

    def cb(frac, msg):
        print(f"[{tag}] {100.0 * frac:5.1f}% {msg}", file=sys.stderr, flush=True)
        return None

    return cb


def _write_json(path, data):
    from ._common import write_json
    write_json(path, data)


def _mesh_from_dsm(a):
    from ..io.ply import write_mesh_ply
    from ..io.raster import read_geotiff
    from ..surface.mesh import decimate, mesh_from_dem

    if not os.path.exists(a.dsm):
        raise InputError(a.dsm, None, "dsm", "file not found")
    dem, _ = read_geotiff(a.dsm, as_dem=True)
    res = mesh_from_dem(dem, step=a.dsm_step)
    n0 = len(res.faces)
    if a.faces and a.faces > 0 and n0 > a.faces:
        res.mesh = decimate(res.mesh, a.faces)
    out = a.out or os.path.join(a.project, "mesh")
    mesh_path = os.path.join(out, "mesh.ply")
    write_mesh_ply(mesh_path, res.vertices, res.faces, comments=[f"2.5D mesh of {os.path.basename(a.dsm)}"])
    d = res.to_dict()
    d.update({"dsm": a.dsm, "mesh": mesh_path, "faces_before_decimation": n0})
    _write_json(os.path.join(out, "mesh_stats.json"), d)
    print(f"2.5D mesh of {a.dsm}: {d['vertices']} vertices, {d['faces']} faces")
    print(f"wrote {mesh_path}")
    return d


def cmd_mesh(a):
    from ..io.ply import read_ply, write_mesh_ply
    from ..surface.mesh import MeshOptions, mesh_from_cloud

    if a.dsm:
        return _mesh_from_dsm(a)
    cloud_path = a.cloud or os.path.join(a.project, "dense", "fused.ply")
    if not os.path.exists(cloud_path):
        raise InputError(cloud_path, None, "cloud", "point cloud not found (run pglab dense first or give --cloud)")
    out = a.out or os.path.join(a.project, "mesh")
    prog = _progress("mesh", a.quiet)
    cloud = read_ply(cloud_path)
    if prog:
        prog(0.0, f"read {len(cloud)} points from {cloud_path}")
    opt = MeshOptions(depth=a.depth, target_faces=a.faces if a.faces and a.faces > 0 else None,
                      trim_factor=a.trim, num_threads=a.threads)
    res = mesh_from_cloud(cloud, opt, progress=prog)
    mesh_path = os.path.join(out, "mesh.ply")
    write_mesh_ply(mesh_path, res.vertices, res.faces, colors=res.vertex_colors,
                   comments=[f"Poisson mesh of {os.path.basename(cloud_path)}"])
    d = res.to_dict()
    d.update({"cloud": cloud_path, "mesh": mesh_path, "options": opt.to_dict()})
    _write_json(os.path.join(out, "mesh_stats.json"), d)
    print(f"mesh: {d['vertices']} vertices, {d['faces']} faces (Poisson depth {d['depth']}, "
          f"{d['faces_poisson']} faces before cleaning) in {d['time_total_s']:.1f} s")
    print(f"wrote {mesh_path}")
    return d


def _load_images(project, a, max_side):
    from PIL import Image as PILImage

    img_dir = a.image_dir or os.path.join(a.project, "images")
    images = {}
    for iid, img in sorted(project.images.items()):
        if not img.oriented:
            continue
        path = os.path.join(img_dir, img.file or f"{iid}.jpg")
        if not os.path.exists(path):
            raise InputError(os.path.join(a.project, "images.csv"), None, "file", f"image file not found: {path}")
        im = PILImage.open(path).convert("RGB")
        if max_side and max(im.size) > max_side:
            s = max_side / max(im.size)
            im = im.resize((max(1, round(im.size[0] * s)), max(1, round(im.size[1] * s))), PILImage.BILINEAR)
        images[iid] = np.asarray(im)
    if not images:
        raise InputError(os.path.join(a.project, "images.csv"), None, "images", "no oriented image in the project")
    return images


def cmd_texture(a):
    import trimesh

    from ..io.mesh_export import export_model
    from ..io.ply import read_mesh_ply
    from ..io.project_csv import read_project
    from ..surface.texture import TextureOptions, bake_texture, uv_atlas

    mesh_path = a.mesh or os.path.join(a.project, "mesh", "mesh.ply")
    if not os.path.exists(mesh_path):
        raise InputError(mesh_path, None, "mesh", "mesh not found (run pglab mesh first or give --mesh)")
    formats = [f.strip().lower() for f in a.formats.split(",") if f.strip()]
    for f in formats:
        if f not in ("obj", "glb", "ply"):
            raise InputError("<arguments>", None, "--formats", f"unknown format '{f}' (obj, glb, ply)")
    if a.size < 8:
        raise InputError("<arguments>", None, "--size", f"{a.size}: must be at least 8")
    out = a.out or os.path.join(a.project, "texture")
    prog = _progress("texture", a.quiet)
    project = read_project(a.project)
    pm = read_mesh_ply(mesh_path)
    mesh = trimesh.Trimesh(pm.vertices, pm.faces, process=False)
    if prog:
        prog(0.0, f"read {len(pm.vertices)} vertices, {len(pm.faces)} faces from {mesh_path}")
    images = _load_images(project, a, a.max_image_side)
    mesh_uv, _ = uv_atlas(mesh, resolution=a.size, padding=max(2, a.size // 1024 + 1), progress=prog)
    res = bake_texture(mesh_uv, project, images, size=a.size, options=TextureOptions(padding=a.padding),
                       progress=prog)
    files = export_model(out, mesh_uv, res.texture, formats=formats, name="model", origin=a.origin)
    d = res.to_dict()
    d.update({"mesh": mesh_path, "files": files, "atlas": {k: v for k, v in mesh_uv.metadata.items()
                                                            if k.startswith("atlas")}})
    _write_json(os.path.join(out, "texture_stats.json"), d)
    print(f"texture {a.size}×{a.size}: {d['faces_textured']} of {d['faces']} faces textured from "
          f"{len(images)} images, {d['seam_edges']} seam edges, {d['time_total_s']:.1f} s")
    for fmt, paths in files.items():
        print(f"wrote {', '.join(paths)}")
    return json.loads(json.dumps(d, default=float))


def add_commands(add):
    p = add("mesh", cmd_mesh, "Poisson mesh of the dense cloud, cleaned and decimated")
    p.add_argument("project")
    p.add_argument("--cloud", help="point cloud PLY with normals (default PROJECT/dense/fused.ply)")
    p.add_argument("--faces", type=int, default=200000, help="target face count after decimation (0 = keep)")
    p.add_argument("--depth", type=int, default=None, help="Poisson octree depth (default: from the point spacing)")
    p.add_argument("--trim", type=float, default=2.5, help="remove faces farther than TRIM × spacing from the points")
    p.add_argument("--threads", type=int, default=-1, help="Poisson threads (-1 = all)")
    p.add_argument("--dsm", help="instead of the cloud: 2.5D mesh of this DSM/DEM GeoTIFF")
    p.add_argument("--dsm-step", type=int, default=1, help="DSM cells per mesh vertex step")
    p.add_argument("--out", help="output folder (default PROJECT/mesh)")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p = add("texture", cmd_texture, "UV atlas + texture from the oriented photos + OBJ/GLB/PLY export")
    p.add_argument("project")
    p.add_argument("--mesh", help="mesh PLY (default PROJECT/mesh/mesh.ply)")
    p.add_argument("--size", type=int, default=4096, help="texture size in texels")
    p.add_argument("--image-dir", help="folder of the photos (default PROJECT/images)")
    p.add_argument("--max-image-side", type=int, default=None, help="downscale photos to this longest side")
    p.add_argument("--padding", type=int, default=4, help="texels of chart dilation")
    p.add_argument("--out", help="output folder (default PROJECT/texture)")
    p.add_argument("--formats", default="obj,glb,ply", help="comma-separated: obj, glb, ply")
    p.add_argument("--origin", default="auto", help="origin offset of the exported vertices: auto, none or X,Y,Z")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
