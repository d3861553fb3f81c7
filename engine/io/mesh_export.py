"""Export textured / coloured meshes: OBJ + MTL + PNG, PLY with vertex colours, glTF binary (.glb).

All writers go through trimesh's exporters for the geometry and write every file of one
export atomically (:func:`engine.io.atomic.write_files_atomically`).

Large coordinates
-----------------
glTF stores positions as float32 and most viewers (Blender included) work in float32 (~7
significant digits), so survey coordinates such as ``(654321.123, 5123456.789, 250.0)`` lose
centimetres.  With ``origin=(X, Y, Z)`` the exported vertices are ``world − origin`` and the
origin is recorded in

* the origin side-car of each model file, ``<file>.json`` (``model.obj.json``, ``model.glb.json``,
  ``model.ply.json``; :mod:`engine.io.sidecar`): ``world = file + origin``.  Every file gets its
  own side-car, also without an origin (``origin`` [0, 0, 0], ``world_coordinates`` true), so a
  glTF shifted automatically (:data:`GLB_MAX_ABS_COORD`) next to an OBJ in world coordinates is
  described exactly;
* a comment in the OBJ and MTL (``# origin X Y Z``) and in the PLY header (``comment origin X Y Z``).

Axes: every format keeps the world axes (Z up), the glTF included (trimesh writes the positions
as given; side-car ``"axes": "world"``).

``origin="auto"`` picks a round number near the centre (:func:`engine.geometry.blender_frame.choose_origin`,
the same rule as the Blender scene origin), so a model at 1 km from its origin keeps 0.1 mm.

UV convention: OBJ / trimesh (``v`` up, texture row 0 = ``v = 1``); trimesh flips ``v`` for glTF.
"""
from __future__ import annotations

import io
import os

import numpy as np

from ..errors import InputError
from .atomic import write_files_atomically
from .sidecar import Axes, finite_origin, origin_sidecar_files

__all__ = ["export_obj", "export_glb", "export_ply", "export_model", "resolve_origin", "sample_texture"]


def resolve_origin(vertices, origin) -> np.ndarray | None:
    """``None`` → None, ``"auto"`` → a round origin near the centre, else a (3,) float array."""
    if origin is None:
        return None
    if isinstance(origin, str):
        if origin == "auto":
            from ..geometry.blender_frame import choose_origin
            V = np.asarray(vertices, float)
            ext = float(np.max(V.max(0) - V.min(0))) if len(V) else 0.0
            round_to = 1000.0 if ext > 100 else (100.0 if ext > 10 else 1.0)
            return choose_origin(V, round_to=round_to)
        if origin in ("none", ""):
            return None
        try:
            origin = [float(x) for x in origin.split(",")]
        except ValueError:
            raise InputError("<arguments>", None, "origin", f"'{origin}': expected X,Y,Z, 'auto' or 'none'") from None
    return finite_origin(origin, "<arguments>")


def _png_bytes(texture) -> bytes:
    from PIL import Image

    t = np.asarray(texture)
    if t.ndim != 3 or t.shape[2] not in (3, 4) or t.dtype != np.uint8:
        raise InputError("<texture>", None, "texture", f"expected an (S, S, 3) uint8 image, got {t.shape} {t.dtype}")
    buf = io.BytesIO()
    Image.fromarray(t).save(buf, format="PNG")
    return buf.getvalue()


def _uv_of(mesh):
    uv = getattr(getattr(mesh, "visual", None), "uv", None)
    if uv is None or len(uv) != len(mesh.vertices):
        raise InputError("<mesh>", None, "uv", "the mesh has no per-vertex UV coordinates (run uv_atlas first)")
    return np.asarray(uv, float)


def _shifted(mesh, origin):
    V = np.asarray(mesh.vertices, float)
    return V - origin if origin is not None else V


def export_obj(path, mesh, texture, origin=None, digits: int = 6) -> list[str]:
    """Write ``path`` (.obj), ``<name>.mtl``, ``<name>.png`` (texture referenced relatively) and
    the origin side-car ``path + ".json"``; returns the paths.

    Parameters
    ----------
    mesh : trimesh.Trimesh with per-vertex UVs (``visual.uv``)
    texture : (S, S, 3) uint8
    origin : None, "auto" or (3,)
    digits : int
        Decimals of the vertex coordinates (6 = µm).
    """
    import trimesh
    from trimesh.exchange.obj import export_obj as _tm_export_obj

    path = os.fspath(path)
    base = os.path.splitext(path)[0]
    name = os.path.basename(base)
    uv = _uv_of(mesh)
    o = resolve_origin(mesh.vertices, origin)
    from PIL import Image
    mat = trimesh.visual.material.SimpleMaterial(image=Image.fromarray(np.asarray(texture)[..., :3]), name=name)
    m = trimesh.Trimesh(_shifted(mesh, o), np.asarray(mesh.faces), process=False,
                        visual=trimesh.visual.TextureVisuals(uv=uv, material=mat))
    text, _ = _tm_export_obj(m, include_normals=False, include_texture=True, return_texture=True,
                             mtl_name=f"{name}.mtl", digits=digits, header=None)
    usemtl = [ln for ln in text.splitlines() if ln.startswith("usemtl")]
    mname = usemtl[0].split(None, 1)[1] if usemtl else name
    head = "# Photogrammetry Lab textured mesh\n"
    if o is not None:
        head += f"# origin {o[0]:.6f} {o[1]:.6f} {o[2]:.6f} (world = vertex + origin)\n"
    if "mtllib" not in text:
        text = f"mtllib {name}.mtl\n" + text
    mtl = ("# Photogrammetry Lab material\n" +
           (f"# origin {o[0]:.6f} {o[1]:.6f} {o[2]:.6f} (world = vertex + origin)\n" if o is not None else "") +
           f"newmtl {mname}\nKa 1.000000 1.000000 1.000000\nKd 1.000000 1.000000 1.000000\n"
           f"Ks 0.000000 0.000000 0.000000\nd 1.0\nillum 1\nmap_Kd {name}.png\n")
    files = {path: head + text, base + ".mtl": mtl, base + ".png": _png_bytes(texture)}
    files.update(origin_sidecar_files(path, o, files=list(files), axes=Axes.WORLD))
    return write_files_atomically(files)


#: largest |coordinate| written to a glTF without an origin shift (float32 keeps ~0.01 mm there)
GLB_MAX_ABS_COORD = 1.0e5


def export_glb(path, mesh, texture, origin=None) -> list[str]:
    """Write a glTF binary with the texture embedded (PNG), positions as float32.

    Without ``origin``, coordinates larger than :data:`GLB_MAX_ABS_COORD` are shifted by an
    automatic round origin anyway (recorded in the side-car and the glTF metadata), since
    float32 would round survey coordinates to decimetres."""
    import trimesh
    from trimesh.exchange.gltf import export_glb as _tm_export_glb
    from PIL import Image

    path = os.fspath(path)
    base = os.path.splitext(path)[0]
    uv = _uv_of(mesh)
    o = resolve_origin(mesh.vertices, origin)
    if o is None and len(mesh.vertices) and float(np.abs(np.asarray(mesh.vertices, float)).max()) > GLB_MAX_ABS_COORD:
        # float32 positions would round survey coordinates (5.5e6 m → 0.5 m steps): shift them
        o = resolve_origin(mesh.vertices, "auto")
    mat = trimesh.visual.material.PBRMaterial(baseColorTexture=Image.fromarray(np.asarray(texture)[..., :3]),
                                              metallicFactor=0.0, roughnessFactor=1.0, doubleSided=False,
                                              name=os.path.basename(base))
    m = trimesh.Trimesh(_shifted(mesh, o), np.asarray(mesh.faces), process=False,
                        visual=trimesh.visual.TextureVisuals(uv=uv, material=mat))
    scene = trimesh.Scene(m)
    if o is not None:
        scene.metadata["pglab_origin"] = [float(x) for x in o]
    data = _tm_export_glb(scene, include_normals=True)
    files = {path: data}
    files.update(origin_sidecar_files(path, o, axes=Axes.WORLD))
    return write_files_atomically(files)


def sample_texture(texture, uv) -> np.ndarray:
    """Bilinear colour ``(N, 3)`` uint8 of the texture at UVs ``(N, 2)`` (v up)."""
    t = np.asarray(texture, np.float32)
    S_h, S_w = t.shape[:2]
    x = np.clip(uv[:, 0] * S_w - 0.5, 0, S_w - 1)
    y = np.clip((1.0 - uv[:, 1]) * S_h - 0.5, 0, S_h - 1)
    x0 = np.minimum(np.floor(x).astype(int), S_w - 2)
    y0 = np.minimum(np.floor(y).astype(int), S_h - 2)
    tx, ty = (x - x0)[:, None], (y - y0)[:, None]
    c = ((1 - ty) * ((1 - tx) * t[y0, x0] + tx * t[y0, x0 + 1]) + ty * ((1 - tx) * t[y0 + 1, x0] + tx * t[y0 + 1, x0 + 1]))
    return np.clip(np.round(c[:, :3]), 0, 255).astype(np.uint8)


def export_ply(path, mesh, texture=None, origin=None, binary: bool = True) -> list[str]:
    """Mesh PLY with per-vertex colours: from ``texture`` at the vertex UVs when given, else the
    mesh's own vertex colours (if any).  Coordinates as double (origin optional)."""
    from .ply import write_mesh_ply

    path = os.fspath(path)
    o = resolve_origin(mesh.vertices, origin)
    colors = None
    if texture is not None:
        colors = sample_texture(texture, _uv_of(mesh))
    else:
        vis = getattr(mesh, "visual", None)
        if vis is not None and getattr(vis, "kind", None) == "vertex":
            colors = np.asarray(vis.vertex_colors)[:, :3]
    comments = [f"origin {o[0]:.6f} {o[1]:.6f} {o[2]:.6f} (world = vertex + origin)"] if o is not None else []
    written = [write_mesh_ply(path, _shifted(mesh, o), mesh.faces, colors=colors, binary=binary, comments=comments)]
    written += write_files_atomically(origin_sidecar_files(path, o, axes=Axes.WORLD))
    return written


def export_model(out_dir, mesh, texture, formats=("obj", "glb", "ply"), name: str = "model", origin=None) -> dict:
    """Export in several formats into ``out_dir``; returns ``{format: [paths]}``.

    ``name`` is made a safe file name (:func:`engine.io.names.safe_name`) and every path is
    checked to stay inside ``out_dir``.

    Every model file comes with its own origin side-car ``<name>.<format>.json`` (module
    docstring), listed among that format's paths."""
    from .names import output_path, safe_name
    out = {}
    o = resolve_origin(mesh.vertices, origin)
    stem = safe_name(name, "name")
    for fmt in formats:
        fmt = fmt.strip().lower()
        target = output_path(out_dir, f"{stem}.{fmt}")
        if fmt == "obj":
            out[fmt] = export_obj(target, mesh, texture, origin=o)
        elif fmt == "glb":
            out[fmt] = export_glb(target, mesh, texture, origin=o)
        elif fmt == "ply":
            out[fmt] = export_ply(target, mesh, texture, origin=o)
        else:
            raise InputError("<arguments>", None, "formats", f"unknown format '{fmt}' (obj, glb, ply)")
    return out
