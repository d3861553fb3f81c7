"""A small oriented scene on disk for the command-line tests (test_data_safety, test_fuzz_cli).

Two nadir-ish photos (160 × 120 px) of a synthetic terrain, their project folder with control
points and observations, a DEM GeoTIFF of the terrain and a point list: everything the
``pglab`` commands need, built in a few tenths of a second.
"""
from __future__ import annotations

import pathlib

import numpy as np

from engine.geometry.camera import Camera
from engine.geometry.collinearity import DEM
from engine.io.project_csv import write_project
from engine.io.raster import write_geotiff
from engine.project import ObjectPoint, Observation
from engine.synthetic import look_at, render, synthetic_project, terrain_surface

POSES = (([200.0, 190.0, 400.0], [205.0, 200.0, 100.0]), ([260.0, 200.0, 380.0], [250.0, 205.0, 100.0]))
#: control points [m] (Z on the terrain is not needed: the tests only use ids and geometry)
POINTS = {"A": (150.0, 150.0, 100.0), "B": (280.0, 160.0, 102.0), "C": (160.0, 260.0, 101.0),
          "D": (290.0, 250.0, 99.0), "E": (220.0, 200.0, 104.0), "F": (240.0, 150.0, 98.0),
          "G": (180.0, 220.0, 103.0), "H": (260.0, 230.0, 100.5)}


def build_scene(root, ids=("IMG1", "IMG2")) -> dict:
    """Write the scene under ``root``; returns its paths (``project``, ``dem``, ``photos``,
    ``points``) and the image ids."""
    from PIL import Image
    from engine.geometry.collinearity import project_pixels, project_with_depth

    root = pathlib.Path(root)
    surf = terrain_surface(seed=3, size=400.0, relief=20.0)
    cam = Camera("c", 160, 120, f=150.0, cx=80.3, cy=59.6, k1=-0.02)
    poses = []
    for X0, target in POSES:
        X0 = np.array(X0)
        poses.append((look_at(X0, target, up=(0, 1, 0)), X0))
    proj = synthetic_project(cam, poses, ids=list(ids))
    photos = root / "photos"
    photos.mkdir(parents=True, exist_ok=True)
    for k, (iid, (R, X0)) in enumerate(zip(ids, poses)):
        img = render(surf, cam, R, X0, supersample=1, steps=16).image
        Image.fromarray(img).save(photos / f"p{k}.png")
        proj.images[iid].file = str(photos / f"p{k}.png")
        for pid, xyz in POINTS.items():
            _, dz = project_with_depth(np.array([xyz]), R, X0, cam.f)
            uv = project_pixels(cam, R, X0, np.array([xyz]))
            if dz[0] < 0 and 0 <= uv[0, 0] < cam.width and 0 <= uv[0, 1] < cam.height:
                proj.observations.append(Observation(iid, pid, uv[0]))
    for pid, xyz in POINTS.items():
        proj.points[pid] = ObjectPoint(id=pid, XYZ=np.array(xyz), sigma=np.full(3, 0.01), role="control")
    pdir = root / "proj"
    write_project(proj, pdir)
    A, B, H = surf.grid(4.0)
    dem = DEM(z=(H[::-1] + surf.origin[2]), x_min=A[0, 0] - 2.0, y_max=B[-1, 0] + 2.0, dx=4.0, dy=4.0)
    write_geotiff(root / "dem.tif", dem.z.astype(np.float32), dem.x_min, dem.y_max, 4.0, 4.0, epsg=32633,
                  nodata=np.nan)
    pts = root / "points.csv"
    pts.write_text("id,X,Y,Z\n" + "".join(f"{k},{x},{y},{z}\n" for k, (x, y, z) in POINTS.items()))
    return {"root": root, "project": pdir, "dem": root / "dem.tif", "photos": photos, "points": pts,
            "ids": list(ids)}


def listing(root) -> set:
    """Every path below ``root`` (relative, folders included)."""
    root = pathlib.Path(root)
    return {str(p.relative_to(root)) for p in root.rglob("*")}
