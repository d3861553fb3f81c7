"""Headless Photogrammetry Lab pipeline: project → orient → mesh → texture → orthos → exports → .blend.

Runs the add-on's operators (through :mod:`addon.api`) exactly as the sidebar panel does, either
inside Blender or with the pip ``bpy`` module::

    python blend_samples/headless_pipeline.py --project DIR --out OUT
    PYTHONPATH=$PWD blender --background --python-use-system-env \
        --python blend_samples/headless_pipeline.py -- --project DIR --out OUT

(the venv's editable install makes ``addon`` and ``engine`` importable from any folder; Blender's
own Python reads ``PYTHONPATH``, here the repository root, only with ``--python-use-system-env``).

``DIR`` is a project folder (cameras.csv, images.csv, points.csv, observations.csv) with the
photos in ``DIR/images`` (or ``--image-dir``).  Steps:

1. import the project (``pglab.import_project``);
2. orient with each method of ``--orient`` in turn (default ``bundle``; e.g.
   ``resection,bundle`` for photos without approximate orientation) — σ0 and check-point RMSE
   are printed;
3. dense matching + Poisson mesh to ``--target-faces`` (``pglab.build_mesh``), UV atlas and
   texture from the photos (``pglab.uv_unwrap``, ``pglab.texture``, ``--texture-size``);
4. one orthographic render per ``--planes`` entry (TOP, FRONT, …) of the mesh at ``--gsd`` or
   ``--scale``/``--dpi`` → ``OUT/ortho_<PLANE>.png`` + ``.pgw`` + ``.json`` (``--tiff`` adds
   GeoTIFF + ``.tfw``);
5. exports ``OUT/model.obj`` (world coordinates, float64 text) + texture, ``OUT/model.glb``,
   the adjustment report ``OUT/model_adjustment.json`` / ``.html``;
6. ``OUT/project.blend`` (texture packed) and ``OUT/pipeline.json`` (every step's numbers).

Exit code 0 on success, 1 when a step fails (its message is printed).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time


def parse_args(argv=None):
    if argv is None:
        argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    from engine.workflows.surface import SurfaceOptions
    st = SurfaceOptions().settings()  # the defaults: the engine's standard profile (as the CLI's)
    ap = argparse.ArgumentParser(prog="headless_pipeline.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--project", required=True, help="project folder")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--image-dir", default="", help="photos (default PROJECT/images)")
    ap.add_argument("--orient", default="bundle", help="comma-separated orient methods, in order")
    ap.add_argument("--snoop", action="store_true", help="bundle: data snooping")
    ap.add_argument("--target-faces", type=int, default=st["target_faces"])
    ap.add_argument("--max-image-size", type=int, default=st["dense_image_size"], help="dense matching image size (px)")
    ap.add_argument("--octree-depth", type=int, default=0, help="Poisson depth (0 = automatic)")
    ap.add_argument("--voxel-size", type=float, default=0.0, help="dense cloud voxel size (m, 0 = off)")
    ap.add_argument("--texture-size", type=int, default=st["texture_size"])
    ap.add_argument("--planes", default="FRONT", help="ortho planes: TOP,FRONT,BACK,LEFT,RIGHT (empty = none)")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--gsd", type=float, default=None, help="ortho pixel size in metres (default 0.005)")
    g.add_argument("--scale", type=float, default=None, help="ortho drawing scale 1:SCALE (with --dpi)")
    ap.add_argument("--dpi", type=float, default=300.0)
    ap.add_argument("--samples", type=int, default=16, help="Cycles samples of the ortho renders")
    ap.add_argument("--tiff", action="store_true", help="also write GeoTIFF orthos")
    ap.add_argument("--no-blend", action="store_true", help="do not save OUT/project.blend")
    return ap.parse_args(argv)


def log(msg):
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def run(args) -> dict:
    """Run the pipeline for parsed ``args``; returns the summary (also written to pipeline.json)."""
    import bpy  # noqa: F401 — Blender's own module or the pip bpy
    from addon import api

    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)
    summary = {"project": os.path.abspath(args.project), "steps": {}}
    t0 = time.time()

    api.new_scene()
    api.import_project(args.project, image_dir=args.image_dir or None)
    summary["steps"]["import"] = bpy.context.scene.pglab.status
    log(summary["steps"]["import"])

    for method in [m.strip() for m in args.orient.split(",") if m.strip()]:
        props = {"snoop": True} if (method == "bundle" and args.snoop) else {}
        res = api.orient(method, **props)
        s = {"sigma0": res.get("sigma0"), "status": bpy.context.scene.pglab.status}
        if "check" in res:
            s["check_rmse"] = (res.get("check") or {}).get("rmse")
        summary["steps"][f"orient_{method}"] = s
        log(s["status"])

    mesh = api.build_mesh(target_faces=args.target_faces, max_image_size=args.max_image_size,
                          octree_depth=args.octree_depth, voxel_size=args.voxel_size)
    summary["steps"]["mesh"] = bpy.context.scene.pglab.status
    log(summary["steps"]["mesh"])
    api.uv_unwrap(mesh, texture_size=args.texture_size)
    api.texture(mesh, texture_size=args.texture_size)
    summary["steps"]["texture"] = bpy.context.scene.pglab.status
    log(summary["steps"]["texture"])

    orthos = {}
    for plane in [p.strip().upper() for p in args.planes.split(",") if p.strip()]:
        meta = api.render_ortho(os.path.join(out, f"ortho_{plane}"), plane=plane, gsd=args.gsd, scale=args.scale,
                                dpi=args.dpi, objects=[mesh], tiff=args.tiff, samples=args.samples,
                                limits='SELECTION', keep_camera=True)
        orthos[plane] = {k: meta[k] for k in ("width_px", "height_px", "gsd_m", "world_file", "files")}
        log(f"ortho {plane}: {meta['width_px']} × {meta['height_px']} px, gsd {meta['gsd_m'] * 1000:.3f} mm")
    summary["steps"]["orthos"] = orthos

    exp = api.export_model(os.path.join(out, "model.obj"), objects=[mesh], coordinates="WORLD", write_report=True)
    summary["steps"]["export_obj"] = {"files": exp["files"], "status": bpy.context.scene.pglab.status}
    log(bpy.context.scene.pglab.status)
    exp = api.export_model(os.path.join(out, "model.glb"), objects=[mesh], write_report=False)
    summary["steps"]["export_glb"] = {"files": exp["files"]}

    if not args.no_blend:
        summary["blend"] = api.save(os.path.join(out, "project.blend"))
        log(f"saved {summary['blend']}")
    summary["seconds"] = round(time.time() - t0, 2)
    summary["faces"] = len(mesh.data.polygons)
    with open(os.path.join(out, "pipeline.json"), "w", encoding="utf-8") as fh:
        json.dump(summary, fh, indent=1, default=str)
    return summary


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        from addon.api import OperatorError
    except ImportError as err:  # no bpy
        print(f"error: Blender's bpy module is not available ({err})", file=sys.stderr)
        return 1
    try:
        s = run(args)
    except OperatorError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    log(f"done in {s['seconds']} s → {os.path.abspath(args.out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
