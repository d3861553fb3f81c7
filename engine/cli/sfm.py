"""``pglab sfm``: structure from motion (pycolmap) + our bundle [+ georeferencing]."""
from __future__ import annotations

import os

import numpy as np

from ._common import parse_selfcal, progress_printer, write_json


def cmd_sfm(a):
    from ..sfm.reconstruction import SfMOptions, run_sfm, georeference
    from ..io.project_csv import write_project
    if not a.verbose:  # COLMAP's own INFO lines; warnings and errors still show
        import pycolmap
        pycolmap.logging.minloglevel = 1
    opts = SfMOptions(max_image_size=a.max_size, matcher=a.matcher, self_calibrate=parse_selfcal(a.self_calibrate),
                      progress=progress_printer(True))
    r = run_sfm(a.images, opts)
    d = {"sfm": r.to_dict()}
    st = r.stats
    print(f"SfM: {len(r.registered)}/{len(r.registered) + len(r.unregistered)} images oriented, "
          f"mean reprojection error {st.get('mean_reprojection_error_px', float('nan')):.3f} px")
    for cid, c in r.project.cameras.items():
        print(f"  camera {cid}: f {c.f:.2f} px, cx {c.cx:.2f}, cy {c.cy:.2f}, k1 {c.k1:.5f}")
    if r.unregistered:
        print(f"  not oriented: {', '.join(r.unregistered)}")
    if a.gcp:
        from ..io.odm import metric_gcps, read_gcp_list
        gl = read_gcp_list(a.gcp)
        gcps, crs = metric_gcps(gl)
        obs = [(o.image, o.gcp, float(o.uv[0]), float(o.uv[1])) for o in gl.observations if o.image in r.project.images]
        check = tuple(a.check.split(",")) if a.check else ()
        g = georeference(r.project, gcps, obs, check_ids=check, sigma=a.gcp_sigma,
                         self_calibrate=parse_selfcal(a.self_calibrate))
        d["georeference"] = g.to_dict()
        d["crs"] = crs
        gd = d["georeference"]
        print(f"georeferenced to {len(gcps)} GCPs ({crs}); see result.json for residuals")
        b = gd.get("bundle") or {}
        for key in ("control", "check"):
            part = b.get(key) or {}
            if part.get("rmse"):
                print(f"  {key} RMSE X %s  Y %s  Z %s" % tuple("-" if v is None else f"{v:.4f}" for v in part["rmse"]))
    elif a.gps or a.geo:
        from ..sfm.gps import georeference_with_gps
        gps = _geo_txt_project(a.geo, r.project) if a.geo else a.images
        g = georeference_with_gps(r, gps, frame="utm" if a.geo else "enu",
                                  self_calibrate=parse_selfcal(a.self_calibrate))
        d["gps"] = g.to_dict()
        print(f"georeferenced to the camera positions ({'geo.txt' if a.geo else 'EXIF GPS'}): "
              f"{len(g.used)} used, {len(g.rejected)} rejected, residual RMS {g.gps_rms:.3f} m")
    write_project(r.project, a.out)
    write_json(os.path.join(a.out, "result.json"), d)
    print(f"project written to {a.out} (result.json inside)")
    return d


def _geo_txt_project(path, project):
    """Camera positions of an ODM geo.txt as a Project of GNSS observations (metric frame)."""
    from ..io.odm import read_geo_txt
    from ..io.exif import utm_forward, utm_zone
    from ..project import Image as PImage, Project as PProject
    geo = read_geo_txt(path)
    out = PProject()
    kind = geo.crs.get("type")
    if kind == "wgs84":
        lon0 = float(np.mean([e.xyz[0] for e in geo.images.values()]))
        zone = utm_zone(lon0)
    for name, e in geo.images.items():
        x = np.asarray(e.xyz, float).copy()
        if kind == "wgs84":
            E, N = utm_forward(x[1], x[0], zone, x[1] >= 0)
            x[:2] = [float(E), float(N)]
        if not np.isfinite(x[2]):
            x[2] = 0.0
        h, v = e.accuracy if e.accuracy is not None else (5.0, 10.0)
        out.images[name] = PImage(name, "", name, X0=x, sigma_X0=np.array([h, h, v], float))
    return out


def add_commands(add) -> None:
    p = add("sfm", cmd_sfm, "structure from motion (pycolmap) + bundle adjustment [+ georeferencing to GCPs]")
    p.add_argument("images", help="folder of photos")
    p.add_argument("--out", required=True, help="project folder to write")
    p.add_argument("--gcp", help="ODM/OpenSfM gcp_list.txt")
    p.add_argument("--check", help="comma-separated GCP names used as check points")
    p.add_argument("--gcp-sigma", type=float, default=0.01, help="σ of the GCP coordinates [m]")
    p.add_argument("--gps", action="store_true", help="without --gcp: georeference to the photos' EXIF GPS")
    p.add_argument("--geo", help="without --gcp: georeference to the camera positions of an ODM geo.txt")
    p.add_argument("--max-size", type=int, default=3000, help="largest image side for SIFT")
    p.add_argument("--matcher", default="exhaustive", choices=["exhaustive", "sequential"])
    p.add_argument("--self-calibrate", default="f,k1", help="IO parameters estimated by our bundle")
    p.add_argument("--verbose", action="store_true", help="show COLMAP's log lines")
