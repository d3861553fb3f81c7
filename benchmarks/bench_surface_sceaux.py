"""Surface chain on Sceaux Castle: SfM → dense cloud → mesh → UV atlas → texture → OBJ/GLB.

Issue 6 ("Real data and benchmark"): the whole surface workflow of seed 1492-1513 (dense
cloud in the SfM workflow, mesh (TIN), texture) on the 11 photos 2832×2128 of
``../shared/data/sceaux_castle``, with per stage the counts, the wall and CPU time and the peak
resident memory, plus quality indicators:

* SfM: registered photos, sparse points, mean / RMS reprojection error (px);
* dense: fused points, median ``n_views``, distance of every SfM point to the nearest fused
  point (median, p90) in % of the object distance D (median distance point ↔ projection
  centres) — the dense surface must run through the bundle-adjusted tie points;
* mesh: faces, Poisson depth, distance of the mesh vertices to the nearest fused point in % of D;
* texture: fraction of faces textured, texel coverage of the atlas, and the colour agreement of
  the texture with the photos: random points on textured faces, texture colour (UV bilinear)
  vs. photo colour at the point's projection, (a) in the view chosen for the face and (b) in
  every *other* view that sees the point (visibility from that view's dense depth map, 1 %):
  mean absolute difference in grey levels (0..255, all three channels);
* export: files, sizes, re-loaded with trimesh (face count).

    .venv/bin/python benchmarks/bench_surface_sceaux.py [--out /tmp/pglab_sceaux]
        [--sfm-size 1000] [--dense-size 800] [--faces 200000] [--texture 4096]
        [--texture-photo-side 0] [--poisson-threads 1] [--threads 2] [--photos N] [--json FILE]

Writes ``OUT/project`` (SfM project), ``OUT/fused.ply``, ``OUT/mesh.ply``,
``OUT/model.{obj,mtl,png,glb}`` and ``OUT/surface_benchmark.json``.  Peak RSS per stage is the
process high-water mark reset at the start of each stage (``/proc/self/clear_refs`` 5;
falls back to the process maximum where that is not possible).  CPU time is user + system of
the process (all threads), so CPU/wall > 1 means parallel work.

The chain is the engine's (:func:`engine.workflows.orient.orient_photos`, the stage functions of
:mod:`engine.workflows.surface`), run stage by stage for the timings; the quality figures are
:mod:`engine.surface.quality`.  ``tests/test_surface_sceaux.py`` runs the same workflow
(reduced sizes, 4 photos) and checks the same figures.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import resource
import time
from dataclasses import asdict, dataclass

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]

from _common import sceaux_images  # noqa: E402
from engine.surface.quality import colour_agreement, sparse_to_dense  # noqa: E402
from engine.workflows.surface import DEFAULT_PROFILE, PROFILES  # noqa: E402

__all__ = ["ChainOptions", "surface_options", "run_chain", "main"]


@dataclass
class ChainOptions:
    """Sizes of the surface chain (see the module docstring)."""

    sfm_size: int = 1000            # SIFT max_image_size (px)
    sfm_features: int = 8192
    dense_size: int = 800           # dense matching max_image_size (px)
    faces: int = PROFILES[DEFAULT_PROFILE]["target_faces"]     # mesh target faces after decimation
    poisson_depth: int | None = None
    poisson_threads: int = 1        # Poisson's OpenMP threads busy-wait on a loaded machine
    texture: int = PROFILES[DEFAULT_PROFILE]["texture_size"]   # texture side (texels)
    texture_photo_side: int = 0     # photos for baking downscaled to this longest side (0 = full)
    threads: int = 2                # COLMAP threads
    formats: tuple = ("obj", "glb")
    colour_samples: int = 20000
    quality_quarter: bool = True    # also compare colours with the photos downscaled 4×
    seed: int = 0


class _Stage:
    """Wall, CPU and peak RSS of one stage (:class:`engine.progress.StageMeter`)."""

    def __init__(self, name, table, log):
        self.name, self.table, self.log = name, table, log

    def __enter__(self):
        from engine.progress import StageMeter
        if self.log:
            self.log(f"[{self.name}] start")
        self.meter = StageMeter().__enter__()
        return self

    def __exit__(self, *exc):
        m = self.meter
        m.__exit__(*exc)
        row = {"wall_s": m.seconds, "cpu_s": m.cpu_seconds, "peak_rss_mb": m.peak_rss_mb,
               "peak_rss_is_stage_peak": m.peak_is_stage_peak}
        self.table[self.name] = row
        if self.log and exc[0] is None:
            self.log(f"[{self.name}] {m.seconds:.1f} s wall, {m.cpu_seconds:.1f} s CPU, "
                     f"peak RSS {m.peak_rss_mb:.0f} MB")
        return False


def _downscale(arr, side):
    if not side or max(arr.shape[:2]) <= side:
        return arr
    from PIL import Image as PILImage

    s = side / max(arr.shape[:2])
    im = PILImage.fromarray(arr)
    return np.asarray(im.resize((max(1, round(arr.shape[1] * s)), max(1, round(arr.shape[0] * s))),
                                PILImage.BILINEAR))


def surface_options(opt: ChainOptions):
    """The chain's sizes as the surface workflow's options (engine.workflows.surface)."""
    from engine.workflows.surface import ExportOptions, OriginMode, SurfaceOptions
    so = SurfaceOptions.from_profile("standard", dense_image_size=opt.dense_size, target_faces=opt.faces,
                                     octree_depth=opt.poisson_depth, texture_size=opt.texture,
                                     texture_photo_max_side=opt.texture_photo_side or None)
    so.mesh.num_threads = opt.poisson_threads
    so.export = ExportOptions(formats=tuple(opt.formats), origin=OriginMode.NONE)
    so.validate()
    return so


def run_chain(paths, options: ChainOptions | None = None, out_dir=None, log=print, texture_views=None,
              mesh_check=True):
    """Run SfM → dense → mesh → atlas → texture → export on the photo files ``paths``.

    ``texture_views``: image files (names) to bake from (default all registered photos).
    Returns ``(report dict, artefacts dict)``; artefacts hold ``project``, ``photos``
    (full-resolution arrays by image id), ``dense`` (DenseResult), ``mesh`` (MeshResult),
    ``mesh_uv``, ``texture`` (TextureResult), ``files``.
    """
    from scipy.spatial import cKDTree

    from engine.io.ply import write_mesh_ply, write_ply
    from engine.sfm.options import SfMOptions
    from engine.workflows.orient import GeoreferencePolicy, OrientOptions, orient_photos
    from engine.workflows.photos import Photos
    from engine.workflows.surface import dense_stage, export_stage, mesh_stage, texture_stage, uv_stage

    opt = options or ChainOptions()
    sopt = surface_options(opt)
    paths = [pathlib.Path(p) for p in paths]
    out = pathlib.Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    stages: dict = {}
    rep: dict = {"photos": len(paths), "options": {k: (list(v) if isinstance(v, tuple) else v)
                                                   for k, v in asdict(opt).items()},
                 "stages": stages, "load_avg_start": list(os.getloadavg()), "cpus": os.cpu_count()}
    art: dict = {}
    t_all = time.perf_counter()

    with _Stage("sfm", stages, log):
        sfm_opt = SfMOptions(max_image_size=opt.sfm_size, max_num_features=opt.sfm_features, num_threads=opt.threads,
                             output_dir=str(out / "project") if out is not None else None)
        sres = orient_photos(paths, OrientOptions(sfm=sfm_opt, georeference=GeoreferencePolicy.NONE)).detail.sfm
    proj = sres.project
    art["project"] = proj
    st = sres.stats
    stages["sfm"].update({"registered": len(sres.registered), "photos": len(paths), "points": st["n_points"],
                          "observations": st["n_observations"],
                          "mean_reprojection_error_px": st["mean_reprojection_error_px"],
                          "rms_reprojection_error_px": st["rms_reprojection_error_px"],
                          "seconds": st["seconds"]})

    # the one photo rule (Image.file is the photo's path)
    loader = Photos(proj)
    with _Stage("load_photos", stages, log):
        photos = {iid: loader.rgb(iid) for iid, im in proj.images.items() if im.oriented}
    art["photos"] = photos
    stages["load_photos"]["photos"] = len(photos)

    with _Stage("dense", stages, log):
        dres = dense_stage(proj, loader, sopt)
        if out is not None:
            write_ply(out / "fused.ply", dres.cloud)
    art["dense"] = dres
    cloud = dres.cloud
    s2d = sparse_to_dense(proj, cloud.xyz)
    D = s2d["object_distance"]
    stages["dense"].update({"points": len(cloud), "pairs": int(sum(1 for p in dres.pairs if p.selected)),
                            "median_n_views": float(np.median(cloud.n_views)),
                            "sparse_to_dense": s2d, "seconds": dres.stats.get("seconds")})

    with _Stage("mesh", stages, log):
        mres = mesh_stage(cloud, sopt)
        if out is not None:
            write_mesh_ply(out / "mesh.ply", mres.vertices, mres.faces, colors=mres.vertex_colors)
    art["mesh"] = mres
    ms = mres.stats
    row = {"vertices": int(len(mres.vertices)), "faces": int(len(mres.faces)), "poisson_depth": ms["depth"],
           "faces_poisson": ms.get("faces_poisson"), "faces_cleaned": ms.get("faces_cleaned"),
           "time_poisson_s": ms["time_poisson_s"], "time_clean_s": ms["time_clean_s"],
           "time_decimate_s": ms["time_decimate_s"]}
    if mesh_check:
        dv = cKDTree(cloud.xyz).query(mres.vertices)[0]
        row["vertex_to_cloud"] = {"median": float(np.median(dv)), "p95": float(np.percentile(dv, 95)),
                                  "median_pct_of_distance": float(100 * np.median(dv) / D),
                                  "p95_pct_of_distance": float(100 * np.percentile(dv, 95) / D)}
    stages["mesh"].update(row)

    with _Stage("uv_atlas", stages, log):
        mesh_uv, _ = uv_stage(mres.mesh, sopt)
    art["mesh_uv"] = mesh_uv
    stages["uv_atlas"].update({"vertices": int(len(mesh_uv.vertices)), "faces": int(len(mesh_uv.faces)),
                               "charts": mesh_uv.metadata.get("atlas_charts"),
                               "atlas_size": mesh_uv.metadata.get("atlas_size"),
                               "utilization": mesh_uv.metadata.get("atlas_utilization")})

    if texture_views is None:
        bake_ids = sorted(photos)
    else:
        names = {pathlib.Path(n).name for n in texture_views}
        bake_ids = sorted(i for i in photos if os.path.basename(proj.images[i].file) in names)
    with _Stage("texture", stages, log):
        bake = loader.scaled(sopt.texture_photo_max_side)
        bake_photos = {i: bake.rgb(i) for i in bake_ids}
        tres = texture_stage(mesh_uv, proj, loader, sopt, image_ids=bake_ids)
    art["texture"] = tres
    art["bake_photos"] = bake_photos
    ts = tres.stats
    stages["texture"].update({"size": opt.texture, "views": len(bake_ids), "faces": ts["faces"],
                              "faces_textured": ts["faces_textured"],
                              "faces_textured_fraction": ts["faces_textured"] / max(ts["faces"], 1),
                              "texel_coverage": ts["coverage"], "texels_covered": ts["texels_covered"],
                              "texels_unsampled": ts["texels_unsampled"], "seam_edges": ts["seam_edges"],
                              "time_visibility_s": ts["time_visibility_s"], "time_raster_s": ts["time_raster_s"],
                              "time_sampling_s": ts["time_sampling_s"],
                              "faces_per_view": ts["faces_per_view"], "gains": tres.gains})

    if out is not None:
        with _Stage("export", stages, log):
            files = export_stage(out, mesh_uv, tres.texture, sopt)
        art["files"] = files
        stages["export"]["files"] = {k: {os.path.basename(p): os.path.getsize(p) for p in v} for k, v in files.items()}
        with _Stage("reload", stages, log):
            import trimesh

            reload = {}
            for fmt in opt.formats:
                m = trimesh.load(out / f"model.{fmt}", force="mesh", process=False)
                reload[fmt] = {"vertices": int(len(m.vertices)), "faces": int(len(m.faces))}
        stages["reload"].update(reload)

    with _Stage("quality", stages, log):
        rep["colour"] = colour_agreement(mesh_uv, tres, proj, photos, dres.depth_maps, n=opt.colour_samples,
                                         seed=opt.seed)
        if opt.quality_quarter:
            small = {i: _downscale(a, max(a.shape[:2]) // 4) for i, a in photos.items()}
            rep["colour_quarter_scale"] = colour_agreement(mesh_uv, tres, proj, small, dres.depth_maps,
                                                           n=opt.colour_samples, seed=opt.seed)
    rep["total_wall_s"] = time.perf_counter() - t_all
    rep["load_avg_end"] = list(os.getloadavg())
    # the stages reset the kernel's high-water mark, which ru_maxrss follows: the largest of both
    rep["peak_rss_mb_process"] = max([resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0]
                                     + [r["peak_rss_mb"] for r in stages.values()])
    return rep, art


def _table(rep) -> str:
    s = rep["stages"]
    lines = ["| stage | result | wall s | CPU s | peak RSS MB |", "|---|---|---|---|---|"]

    def row(name, text):
        if name in s:
            r = s[name]
            lines.append(f"| {name} | {text} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | {r['peak_rss_mb']:.0f} |")

    if "sfm" in s:
        r = s["sfm"]
        row("sfm", f"{r['registered']}/{r['photos']} registered, {r['points']} points, reprojection mean "
                   f"{r['mean_reprojection_error_px']:.2f} px (RMS {r['rms_reprojection_error_px']:.2f})")
    row("load_photos", f"{s.get('load_photos', {}).get('photos')} photos, full resolution")
    if "dense" in s:
        r = s["dense"]
        q = r["sparse_to_dense"]
        row("dense", f"{r['points']} points from {r['pairs']} pairs, median n_views {r['median_n_views']:.0f}; "
                     f"SfM point → fused: median {q['median_pct_of_distance']:.3f} %, p90 "
                     f"{q['p90_pct_of_distance']:.3f} % of D = {q['object_distance']:.2f}")
    if "mesh" in s:
        r = s["mesh"]
        vc = r.get("vertex_to_cloud", {})
        row("mesh", f"Poisson depth {r['poisson_depth']}: {r['faces_poisson']} → {r['faces_cleaned']} → "
                    f"**{r['faces']} faces**, {r['vertices']} vertices; vertex → fused median "
                    f"{vc.get('median_pct_of_distance', float('nan')):.3f} %, p95 "
                    f"{vc.get('p95_pct_of_distance', float('nan')):.3f} % of D")
    if "uv_atlas" in s:
        r = s["uv_atlas"]
        row("uv_atlas", f"{r['charts']} charts, {r['vertices']} vertices, atlas {r['atlas_size']}, "
                        f"utilisation {r['utilization']:.2f}")
    if "texture" in s:
        r = s["texture"]
        row("texture", f"{r['size']}² from {r['views']} photos: {100 * r['faces_textured_fraction']:.1f} % of "
                       f"faces textured, {100 * r['texel_coverage']:.1f} % of texels in charts, "
                       f"{r['seam_edges']} seam edges")
    if "export" in s:
        fs = s["export"]["files"]
        txt = ", ".join(f"{n} {b / 1e6:.1f} MB" for v in fs.values() for n, b in v.items())
        row("export", txt)
    if "reload" in s:
        row("reload", ", ".join(f"{k}: {v['faces']} faces" for k, v in s["reload"].items()
                                if isinstance(v, dict)))
    c = rep.get("colour", {})
    nan = float("nan")
    row("quality", f"texture vs photo colour (MAD, grey levels): chosen view {c.get('chosen_view_mad', 0):.1f} "
                   f"(× its seam gain: {c.get('chosen_view_mad_levelled') or nan:.1f}), "
                   f"other views {c.get('other_views_mad') or nan:.1f} "
                   f"(with a fitted gain per photo: {c.get('other_views_mad_gain_fitted') or nan:.1f}) "
                   f"({c.get('other_views_pairs', 0)} point-view pairs; chosen photo vs other photo at the same points "
                   f"{c.get('photo_pairs_mad_gain_fitted') or nan:.1f}); randomly paired points "
                   f"{c.get('shuffled_mad') or float('nan'):.1f}")
    q = rep.get("colour_quarter_scale")
    if q:
        lines.append(f"| quality, photos ¼ scale | chosen view {q['chosen_view_mad']:.1f} (× gain "
                     f"{q.get('chosen_view_mad_levelled') or nan:.1f}), other views {q.get('other_views_mad') or nan:.1f} "
                     f"(gain fitted {q.get('other_views_mad_gain_fitted') or nan:.1f}), photo vs photo "
                     f"{q.get('photo_pairs_mad_gain_fitted') or nan:.1f} | | | |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    ap.add_argument("--out", default="/tmp/pglab_sceaux")
    ap.add_argument("--photos", type=int, default=0, help="use only the first N photos (0 = all 11)")
    d = ChainOptions()
    ap.add_argument("--sfm-size", type=int, default=d.sfm_size)
    ap.add_argument("--sfm-features", type=int, default=d.sfm_features)
    ap.add_argument("--dense-size", type=int, default=d.dense_size)
    ap.add_argument("--faces", type=int, default=d.faces)
    ap.add_argument("--poisson-depth", type=int, default=None)
    ap.add_argument("--poisson-threads", type=int, default=d.poisson_threads)
    ap.add_argument("--texture", type=int, default=d.texture, help="texture side in texels")
    ap.add_argument("--texture-photo-side", type=int, default=0, help="downscale photos for baking (0 = full)")
    ap.add_argument("--threads", type=int, default=d.threads, help="COLMAP threads")
    ap.add_argument("--formats", default="obj,glb")
    ap.add_argument("--json", default=None, help="JSON file (default OUT/surface_benchmark.json)")
    a = ap.parse_args(argv)
    folder = sceaux_images(a.data)
    if folder is None:
        return 2
    paths = sorted(folder.glob("*.JPG"))
    if a.photos:
        paths = paths[:a.photos]
    opt = ChainOptions(sfm_size=a.sfm_size, sfm_features=a.sfm_features, dense_size=a.dense_size, faces=a.faces,
                       poisson_depth=a.poisson_depth, poisson_threads=a.poisson_threads, texture=a.texture,
                       texture_photo_side=a.texture_photo_side, threads=a.threads,
                       formats=tuple(f.strip() for f in a.formats.split(",") if f.strip()))
    t0 = time.perf_counter()

    def log(msg):
        print(f"{time.perf_counter() - t0:8.1f} s  {msg}  (load {os.getloadavg()[0]:.1f})", flush=True)

    rep, _ = run_chain(paths, opt, out_dir=a.out, log=log)
    rep["date_utc"] = time.strftime("%Y-%m-%d %H:%M", time.gmtime())
    print(f"\nSceaux Castle surface chain, {len(paths)} photos, {os.cpu_count()} cores, load "
          f"{rep['load_avg_start'][0]:.1f} → {rep['load_avg_end'][0]:.1f}, total {rep['total_wall_s']:.0f} s, "
          f"process peak RSS {rep['peak_rss_mb_process']:.0f} MB")
    print(_table(rep))
    target = pathlib.Path(a.json) if a.json else pathlib.Path(a.out) / "surface_benchmark.json"
    tmp = target.with_suffix(target.suffix + ".tmp")
    tmp.write_text(json.dumps(rep, indent=1, default=float))
    os.replace(tmp, target)
    print(f"wrote {target}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
